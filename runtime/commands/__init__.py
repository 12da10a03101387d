"""One module per `dynam3d` subcommand: `HELP`, `add_arguments(parser)`, `main(args) -> int`."""
