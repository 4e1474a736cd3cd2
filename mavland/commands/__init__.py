"""One module per `mavland` subcommand (see mavland.cli)."""
