"""Reading a scene file's JSON (`read_scene_json`), in a module that imports nothing of
JAX: the command line refuses a scene file that is missing or is not JSON before JAX is
loaded. What the keys mean and how they are checked: `jaxphong._scene_file`."""

from __future__ import annotations

import json
import os

from ._errors import SceneError


class _Object(dict):
    """A JSON object as read, remembering the keys that appeared more than once."""

    duplicates: tuple = ()


def _object_pairs(pairs):
    obj = _Object(pairs)
    if len(obj) != len(pairs):
        seen, dup = set(), []
        for k, _ in pairs:
            if k in seen and k not in dup:
                dup.append(k)
            seen.add(k)
        obj.duplicates = tuple(dup)
    return obj


def read_scene_json(path: str | os.PathLike) -> dict:
    """The parsed JSON of the scene file at `path` (objects as `_Object`s, which remember
    duplicated keys), not yet checked as a scene.

    Raises:
        SceneError: naming the file: not found, a directory, unreadable, not JSON.
    """
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh, object_pairs_hook=_object_pairs)
    except FileNotFoundError:
        raise SceneError(f"{path}: scene file not found") from None
    except IsADirectoryError:
        raise SceneError(f"{path}: is a directory, not a scene file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise SceneError(f"{path}: cannot read scene file ({e})".replace("\n", " ")) from None
    except json.JSONDecodeError as e:
        raise SceneError(f"{path}: not valid JSON ({e})") from None
    except RecursionError:
        raise SceneError(f"{path}: the file's top level: nested too deeply to read "
                         f"(a scene needs 4 levels)") from None
    except ValueError as e:  # e.g. an integer of more than 4300 digits
        raise SceneError(f"{path}: not a usable JSON file ({e})") from None
    return data
