"""The data root: where the configs look for corpora, datasets and caches.

One directory, named by the environment variable ``VQM_DATA_ROOT``; unset or
empty, it is ``data/`` in the checkout (ignored by git). A relative value is
taken from the checkout's root, so ``VQM_DATA_ROOT=../shared/data`` means the
same from any working directory. Layout under the root:

    chess/*.pgn.xz               PGN corpus (train-000..003, valid-000, valid-fics-000)
    chess/single/, chess/two/    Beam datasets (``beam_jobs.pgn_to_tfrecord``)
    chess/single/labelled/ ...   code-labelled copies (``pipeline.label_codes``)
    cache/                       learner caches (state VQVAE transitions)

Configs call these functions when they are built, so set the variable before a
command starts; a single field can still be overridden as usual
(``--config.data.train_pgn=...``). README ("Data root") shows how to point the
root at a shared corpus.
"""

from __future__ import annotations

import os
import pathlib

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]
ENV_VAR = "VQM_DATA_ROOT"
DEFAULT_DATA_ROOT = REPO_ROOT / "data"


def data_root() -> str:
    """Absolute data root: ``$VQM_DATA_ROOT`` (relative: from the checkout) or ``data/``.

    Raises ValueError naming the variable when it names something that is not a
    directory (a missing directory is fine: jobs create what they write).
    """
    value = os.environ.get(ENV_VAR, "")
    if not value:
        return str(DEFAULT_DATA_ROOT)
    root = pathlib.Path(value).expanduser()
    root = root if root.is_absolute() else REPO_ROOT / root
    if root.exists() and not root.is_dir():
        raise ValueError(f"{ENV_VAR}={value!r}: {root} is not a directory")
    return os.path.normpath(root)


def data_path(*parts: str) -> str:
    """``data_root()/parts...`` (a file, directory or glob under the root)."""
    return os.path.join(data_root(), *parts)


def chess_corpus(name: str = "") -> str:
    """The PGN corpus directory ``ROOT/chess``, or the file ``name`` in it."""
    return data_path("chess", name) if name else data_path("chess")


def describe() -> str:
    """Where the root comes from, for error messages about missing data."""
    value = os.environ.get(ENV_VAR, "")
    source = f"{ENV_VAR}={value!r}" if value else f"default; set {ENV_VAR} to change it"
    return f"data root {data_root()} ({source})"
