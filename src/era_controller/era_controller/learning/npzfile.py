"""Reading the labelled-state files that ``era distill`` and ``era distill-track`` take
(``--data``): one place that opens an ``.npz`` safely and says in one line
what is wrong with a file that is not one (numpy's own message for a text
file advises loading it with pickle)."""

from __future__ import annotations

import os
import zipfile
from typing import Dict, Mapping

import numpy as np

__all__ = ["read_arrays"]


def read_arrays(path, dtypes: Mapping[str, type], what: str) -> Dict[str, np.ndarray]:
    """The arrays ``dtypes`` names (key -> dtype) from the ``.npz`` at ``path``,
    without pickles; one ValueError ``"<path>: not <what> (<why>)"`` for a file
    that is missing, not a zip archive, lacks a key or holds another kind."""
    def refuse(why: str) -> ValueError:
        return ValueError(f"{os.fspath(path)}: not {what} ({why})")

    if os.path.isdir(path):
        raise refuse("a folder")
    try:
        with open(path, "rb"):
            pass
    except OSError as exc:                              # missing, unreadable
        raise refuse(exc.strerror or type(exc).__name__) from None
    if not zipfile.is_zipfile(path):                     # before numpy, which reads text as a pickle
        raise refuse("not an .npz archive")
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in dtypes if k not in z.files]
            held = sorted(z.files)
            arrays = {} if missing else {k: np.asarray(z[k], dtype=t) for k, t in dtypes.items()}
    except (OSError, ValueError, EOFError, TypeError, zipfile.BadZipFile) as exc:
        if "pickle" in str(exc):                          # numpy's words for an object array
            raise refuse("it holds Python objects, which are not read: plain arrays only") from None
        raise refuse(f"{type(exc).__name__}: {exc}") from None
    if missing:
        raise refuse(f"missing the arrays {', '.join(missing)}; it holds {held or 'none'}")
    return arrays
