"""The two kinds of bad input; each message is one line naming the key or path, the value and what is allowed."""


class ConfigError(ValueError):
    """A bad setting: the message is one line naming the key, the value and what is allowed."""


class UsageError(Exception):
    """Bad command-line input (a path, a flag); the message is one line."""
