"""The one check every learned-model adapter makes before loading: is its user-given local checkpoint there?

Nothing is ever downloaded; a missing path fails with :class:`~drops_core.errors.MissingCheckpointError` naming
the file, where it comes from and how to pass its path.
"""

from __future__ import annotations

from pathlib import Path

from drops_core.errors import MissingCheckpointError


def require_checkpoint(path, user: str, what: str, where: str, how: str) -> Path:
    """The existing local checkpoint ``path`` (``~`` expanded), else MissingCheckpointError.

    user: who needs it ("provider 'sam2'"); what: the file ("a SAM2 checkpoint (e.g. sam2.1_hiera_large.pt)");
    where: its source (a URL); how: how to pass its path ("--set masks.sam2_checkpoint=/path/to/file").
    """
    if path is None or str(path).strip() == "":
        raise MissingCheckpointError(
            f"{user} needs {what}, and no checkpoint path is set. Download it from {where} and pass {how}; "
            f"nothing is downloaded automatically"
        )
    p = Path(str(path)).expanduser()
    if not p.exists():
        raise MissingCheckpointError(
            f"{user}: checkpoint file not found: {p}. Download {what} from {where} and "
            f"pass {how} pointing at the local file"
        )
    return p


def safe_torch_load(path, map_location="cpu", what: str = "checkpoint"):
    """``torch.load(path, weights_only=True)``: tensors, numbers, strings and plain containers only, so a file with a
    planted pickle (any other object, e.g. one whose ``__reduce__`` calls ``os.system``) is refused before anything
    in it runs. A refused or unreadable file raises MissingCheckpointError naming it."""
    import pickle

    import torch

    try:
        return torch.load(str(path), map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise MissingCheckpointError(
            f"refusing to load {what} {path}: it holds objects other than tensors and plain containers, which "
            f"torch.load(weights_only=True) will not unpickle (they could run code): {first}. Use a state_dict "
            f"saved with torch.save(model.state_dict(), ...) or delete the file"
        ) from e
    except Exception as e:  # corrupt / truncated / not a torch file
        raise MissingCheckpointError(f"cannot load {what} {path} with torch.load: {e}") from e
