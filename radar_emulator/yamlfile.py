"""Small YAML files from users (scenes' neighbours: calibrations, field maps, sweeps), read whole
but bounded: one reader, so every such file is refused the same way."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def load_yaml_file(path: Path, max_bytes: int, error: type[Exception], label: str, limit_name: str) -> Any:
    """``yaml.safe_load`` of ``path``; ``error(message)`` naming ``label`` for a file that is
    unreadable, over ``max_bytes`` (``limit_name`` says which limit), not UTF-8 or not YAML
    (a document nested too deeply to parse included)."""
    import yaml

    try:
        size = path.stat().st_size
        if size > max_bytes:
            raise error(f"{label}: {size} bytes, over the limit of {max_bytes} ({limit_name})")
        return yaml.safe_load(path.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as e:
        raise error(f"{label}: byte {e.start}: not UTF-8 text ({e.reason})") from None
    except OSError as e:
        raise error(f"{label}: cannot read: {e.strerror or e}") from None
    except yaml.YAMLError as e:
        raise error(f"{label}: not valid YAML: {e}") from None
    except RecursionError:
        raise error(f"{label}: not valid YAML: nested too deeply") from None
