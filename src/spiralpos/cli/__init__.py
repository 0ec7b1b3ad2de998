"""The ``spiralpos`` command line: thin wrappers that parse, call the library and print.

Each sub-command lives in its own module ``cmd_<name>.py`` exposing ``register(sub)``;
:mod:`spiralpos.cli.main` discovers them, so adding a command touches no other file.
"""
