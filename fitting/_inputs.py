"""The files of one fit read and checked before any work (`read_inputs`), and the
RESULT.json record of its result (`result_json`): what `jaxphong fit` and each problem of
`jaxphong fit-many` share."""

from __future__ import annotations

import os


def read_inputs(scene_paths, target_paths, mask_paths, *, free: str, free_label: str = "--free",
                encoding="auto", srgb: bool = False, allow_outside: bool = False):
    """(scenes, targets, masks) of one fit, every file read and checked before any work:
    bad input writes nothing. `mask_paths`: none, one for all targets, or one per target;
    `free_label` names where `free` came from in a message. Targets are
    `fitting.TargetImage`s, read with `encoding` ("srgb" where `srgb` is set);
    `allow_outside`: see `jaxphong.load_scene`."""
    import jaxphong as jp

    from . import FitError, ParameterError, resolve
    from ._io import load_mask
    from ._photo import read_target

    scenes = [jp.load_scene(p, allow_outside=allow_outside) for p in scene_paths]
    masks = list(mask_paths or [])
    try:
        targets = [read_target(p, "srgb" if srgb else encoding) for p in target_paths]
        mask_images = [load_mask(m) for m in masks]
        for path, scene, target in zip(target_paths, scenes, targets):
            if target.shape[:2] != (scene.height, scene.width):
                raise FitError(f"{path}: target is {target.shape[1]}x{target.shape[0]} but its scene renders "
                               f"{scene.width}x{scene.height} (targets are not resized)")
        if len(mask_images) == 1:
            mask_images = mask_images * len(targets)
        for m, path, scene in zip(mask_images, masks * len(targets), scenes):
            if m.shape != (scene.height, scene.width):
                raise FitError(f"{path}: mask is {m.shape[1]}x{m.shape[0]}, scene renders {scene.width}x{scene.height}")
        if free.strip() != "auto":
            for s in scenes:
                resolve(free, s)
            if any(p.owner == "exposure" for p in resolve(free, scenes[0])):
                from ._params import exposures
                exposures(len(scenes))  # a gain a target after the first: two targets at least
    except ParameterError as e:
        from jaxphong.cli import CliError
        raise CliError(f"{free_label}: {e}") from None
    return scenes, targets, mask_images


def result_json(result, *, command, scene_paths, target_paths, mask_paths=(), srgb: bool = False,
                free_given: str, encoding="auto", map_files=None, mesh_file=None) -> dict:
    """What RESULT.json holds for one fit (`fitting._io.result_to_dict`): the outcome, the
    values, and the inputs that repeat it, the scenes naming their meshes by full path."""
    from ._io import result_to_dict

    record = {"command": list(command), "scenes": [os.path.abspath(p) for p in scene_paths],
              "targets": [os.path.abspath(p) for p in target_paths],
              "masks": [os.path.abspath(p) for p in mask_paths], "encoding": "srgb" if srgb else str(encoding),
              "free_given": free_given}
    return result_to_dict(result, mesh_dirs=[os.path.dirname(os.path.abspath(p)) for p in scene_paths],
                          inputs=record, map_files=map_files, mesh_file=mesh_file)
