"""Command-line entry points of youbot-hil (one module per group of subcommands)."""
