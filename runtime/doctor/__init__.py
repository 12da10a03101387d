"""`dynam3d doctor`: one line per thing a robot needs, ok or what to do (runtime/doctor/checks.py)."""
