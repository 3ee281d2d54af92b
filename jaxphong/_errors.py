"""Exceptions shared by the command-line layers."""


class CliError(Exception):
    """Bad input on the command line: printed as one line, exit code 2."""
