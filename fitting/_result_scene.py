"""A fitted scene out of a fit's RESULT.json, for `jaxphong render RESULT.json`."""

from __future__ import annotations

import json
import os


def is_result(data) -> bool:
    """Whether parsed JSON is a `jaxphong fit` result (not a scene file): its fitted
    `scenes` beside the fit's own keys."""
    return isinstance(data, dict) and "scenes" in data and ("status" in data or "params" in data)


def load_scene_or_result(path: str, index: int | None = None, **options):
    """The scene of a scene file, or the fitted scene of target `index` (default 0) of a
    RESULT.json (its meshes named by full path, as `jaxphong fit` writes them).
    `options`: `jaxphong.load_scene`'s (`allow_outside`).

    Raises:
        CliError: `index` with a scene file, or outside the result's scenes; a result
            without fitted scenes. A scene's own errors are `jaxphong.SceneError`s.
    """
    import jaxphong as jp
    from jaxphong.cli import CliError

    data = None
    try:
        with open(path, "rb") as fh:
            data = json.loads(fh.read().decode("utf-8"))
    except (OSError, ValueError, RecursionError):
        pass  # the scene loader says what is wrong with the file
    if not is_result(data):
        if index is not None:
            raise CliError(f"--target-index: only with a RESULT.json of jaxphong fit; {path} is a scene file")
        return jp.load_scene(path, **options)
    scenes = data["scenes"]
    if not isinstance(scenes, list) or not scenes:
        raise CliError(f"{path}: a fit's result without fitted scenes (status {data.get('status')!r}): "
                       "nothing to render")
    k = 0 if index is None else index
    if not 0 <= k < len(scenes):
        raise CliError(f"--target-index: {path} has {len(scenes)} fitted scene{'s' if len(scenes) > 1 else ''} "
                       f"(0 to {len(scenes) - 1}), got {k}")
    return jp.scene_from_dict(scenes[k], base_dir=os.path.dirname(os.path.abspath(path)),
                              source=f"{path}: scenes[{k}]", **options)
