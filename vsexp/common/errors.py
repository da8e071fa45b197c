"""vsexp's own exceptions: the CLI turns any `VsexpError` into a one-line message and exit code 2.

Bad input (a TOML file, a `--set` override, a result folder) is expected and must be reported
without a traceback, so every check raises one of these with enough context to fix the input.
"""

from __future__ import annotations


class VsexpError(Exception):
    """Base class of every error vsexp reports to a user as a clean message."""


class SpecError(VsexpError):
    """A mistake in an experiment file or an override: where it is and what was expected.

    `file` names the source (a path, or "--set" for an override), `key` the dotted key path
    (None when the problem is the whole file), `message` what was wrong and what was expected.
    """

    def __init__(self, file: object, key: str | None, message: str) -> None:
        self.file = str(file) if file is not None else "<input>"
        self.key = key
        self.message = message
        super().__init__(str(self))

    def __str__(self) -> str:
        text = " ".join(self.message.split())  # one line, whatever the message contained
        if self.key is None:
            return f"{self.file}: {text}"
        return f"{self.file}: {self.key}: {text}"

    def __reduce__(self):  # picklable across worker processes
        return (type(self), (self.file, self.key, self.message))


class Source:
    """Where the values of one experiment came from: its file, or `--set` for overridden keys.

    Validators call `error(key, message)` so that a bad override is blamed on `--set`, not on
    the file that never contained it.
    """

    def __init__(self, file: object, overridden: set[str] | None = None) -> None:
        self.file = str(file)
        self.overridden: set[str] = set(overridden or ())

    def file_for(self, key: str | None) -> str:
        """'--set' if the key (or a table above it) was overridden, else the file."""
        if key is not None:
            for k in self.overridden:
                if key == k or key.startswith(k + "."):
                    return "--set"
        return self.file

    def error(self, key: str | None, message: str) -> SpecError:
        """A SpecError for `key`, attributed to the file or to `--set`."""
        return SpecError(self.file_for(key), key, message)
