"""The common kit every package uses and none owns: exit codes and the configuration error (`errors`), atomic
file writes (`atomic`), TOML in and out (`toml_io`), the command-line convention (`cli_args`). It imports none of
ours."""
