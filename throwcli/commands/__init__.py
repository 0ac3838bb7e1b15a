"""One module per command group; each registers its commands on :data:`throwcli.cli_base.app`."""
