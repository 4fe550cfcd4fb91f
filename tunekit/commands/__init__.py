"""Built-in commands of ``tunekit``, one module per command or command group.

These modules hold only the click layer and import torch, the plugins and the implementation inside
the command bodies, so that ``tunekit COMMAND --help`` and shell completion answer at once. A new
built-in command is one line in ``tunekit.cli.BUILTIN_COMMANDS`` (``tests/test_cli_fast.py`` checks
that its module imports without torch).
"""
