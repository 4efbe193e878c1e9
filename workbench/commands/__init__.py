"""CLI commands, one module per area; `workbench.cli` lists every command and group once."""
