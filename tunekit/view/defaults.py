"""Where the view listens unless told otherwise (no imports: the command line reads these for --help)."""

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
