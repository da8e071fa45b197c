"""Where a stored experiment's [expect] came from: its file and --set options, and whether the
file was edited since the run."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from vsexp.store.manifest import Manifest


def expect_source(file: str | None, overrides: Any) -> str:
    """Where an [expect] table was read: the file, and any --set of the run."""
    sets = " ".join(f"--set {x}" for x in overrides or ())
    return f"{file}" + (f" with {sets}" if sets else "")


def edited_since(manifest: Manifest) -> str | None:
    """The experiment file a manifest names, if it now differs from the text its last run
    recorded (an [expect] edited since: `vsexp run` records it, computing nothing again)."""
    from pathlib import Path

    file = manifest.experiment_file
    try:
        edited = file is not None and Path(file).read_text(encoding="utf-8") != \
            manifest.experiment_text
    except (OSError, UnicodeError):  # moved or gone: the recorded table is all there is
        return None
    return file if edited else None
