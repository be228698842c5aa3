"""The `cpgjax` subcommands that are not modules of their own (cpgjax/cli.py dispatches): each
module declares its arguments (`add_arguments(parser)`) and runs them (`run(args) -> int`)."""
