"""The ``motioncal`` subcommands, one module each; ``service.cli`` lists and registers them."""
