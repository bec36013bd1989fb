"""Folders that work ends by writing to: checked before the work starts."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def writable_folder(folder: Path, what: str) -> Path:
    """``folder``, made if missing, once a file could be written there; else one ValueError line.
    Commands call it before hours of work that end in a write there."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".vital-write-test-")
        os.close(fd)
        os.unlink(probe)
    except OSError as error:
        raise ValueError(f"{what} {folder} is not writable: {error.strerror or error}") from None
    return folder
