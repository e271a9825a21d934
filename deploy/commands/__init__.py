"""One module per `cfswarm` subcommand.

Each module defines NAME, HELP, add_arguments(parser) and run(args) -> int, and imports what it
needs inside run() so that `cfswarm --help` stays fast. deploy/cli.py finds them here.
"""
