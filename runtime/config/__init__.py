"""Robot configuration: one TOML file per robot, validated before anything moves."""

from runtime.config.robot import RobotConfig, load_robot_config

__all__ = ["RobotConfig", "load_robot_config"]
