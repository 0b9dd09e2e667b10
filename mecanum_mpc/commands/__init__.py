"""Subcommands of the mecanum-mpc command line, one module each."""
