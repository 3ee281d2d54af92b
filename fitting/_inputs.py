"""The files of one fit read and checked before any work (`read_inputs`), and the
RESULT.json record of its result (`result_json`): what `jaxphong fit` and each problem of
`jaxphong fit-many` share."""

from __future__ import annotations

import contextlib
import os


def read_inputs(scene_paths, target_paths, mask_paths, *, free: str, free_label: str = "--free",
                encoding="auto", srgb: bool = False, allow_outside: bool = False, targets=None,
                mask_images=None):
    """(scenes, targets, masks) of one fit, every file read and checked before any work:
    bad input writes nothing. `mask_paths`: none, one for all targets, or one per target;
    `free_label` names where `free` came from in a message. Targets are
    `fitting.TargetImage`s, read with `encoding` ("srgb" where `srgb` is set);
    `allow_outside`: see `jaxphong.load_scene`; `targets`: the `TargetImage`s of
    `target_paths` where they were read already (the command line's check), else read
    here; `mask_images` likewise, of `mask_paths`."""
    import jaxphong as jp

    from . import ParameterError, resolve
    from ._photo import read_target
    from ._pixels import load_mask

    scenes = [jp.load_scene(p, allow_outside=allow_outside) for p in scene_paths]
    masks = list(mask_paths or [])
    try:
        if targets is None:
            targets = [read_target(p, "srgb" if srgb else encoding) for p in target_paths]
        if mask_images is None:
            mask_images = [load_mask(m) for m in masks]
        sizes = [(s.width, s.height) for s in scenes]
        check_sizes(target_paths, targets, sizes)
        mask_images = check_mask_sizes(masks, mask_images, sizes)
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


def check_sizes(target_paths, targets, sizes) -> None:
    """Each target the size (width, height) its scene renders (FitError); no JAX."""
    from ._checks import FitError

    for path, target, (width, height) in zip(target_paths, targets, sizes):
        if target.shape[:2] != (height, width):
            raise FitError(f"{path}: target is {target.shape[1]}x{target.shape[0]} but its scene renders "
                           f"{width}x{height} (targets are not resized)")


def check_mask_sizes(mask_paths, masks, sizes) -> list:
    """Each mask the size (width, height) its scene renders (FitError); no JAX. One mask
    serves every target: the masks, one per target."""
    from ._checks import FitError

    if len(masks) == 1:
        masks, mask_paths = masks * len(sizes), list(mask_paths) * len(sizes)
    for path, mask, (width, height) in zip(mask_paths, masks, sizes):
        if mask.shape != (height, width):
            raise FitError(f"{path}: mask is {mask.shape[1]}x{mask.shape[0]}, scene renders {width}x{height}")
    return masks


def check_free_in_scenes(free: str, read: list, free_label: str = "--free") -> None:
    """--free against each scene as `jaxphong.cli.check_scene_file` read it ((outline,
    values) each): the lights and materials it names are the scene's (CliError, with the
    message `fitting.resolve` gives, which checks the same with `_resolve.resolve_names`);
    no JAX."""
    from types import SimpleNamespace

    import numpy as np

    from jaxphong.cli import CliError

    from ._names import ParameterError
    from ._resolve import resolve_names

    if free.strip() == "auto":
        return
    for outline, values in read:
        lights = values["lights"]
        scene = SimpleNamespace(
            lights=SimpleNamespace(count=len(lights), position=np.array([l["position"] for l in lights]),
                                   spot_cutoff=np.array([l["spot_cutoff"] for l in lights])),
            material_names=outline.material_names, back_material=True if outline.back else None,
            mesh=SimpleNamespace(vertex_colors=True if outline.vertex_colors else None))
        try:
            resolve_names(free, scene)
        except ParameterError as e:
            raise CliError(f"{free_label}: {e}") from None


def check_images(paths, what: str) -> None:
    """Each image file there and of a structure its reader decodes (CliError); no JAX.
    What its pixels hold is checked as it is read (`fitting.read_target`)."""
    from ._image_kind import check_image_file

    with _refused():
        for path in paths:
            check_image_file(path, what)


def read_targets(paths, encoding, sizes=None) -> list:
    """The target images read and their pixels checked (`fitting.read_target`, NumPy
    only: CliError before JAX loads), and each the size (width, height) of `sizes` (its
    scene's), kept for the fit: each file is decoded once."""
    from ._photo import read_target

    with _refused():
        targets = [read_target(p, encoding) for p in paths]
        if sizes is not None:
            check_sizes(paths, targets, sizes)
    return targets


def read_masks(paths, sizes=None) -> list:
    """The mask images read and checked (`fitting._pixels.load_mask`, NumPy only: CliError
    before JAX loads), and each the size (width, height) of `sizes` (its scene's), kept for
    the fit."""
    from ._pixels import load_mask

    with _refused():
        masks = [load_mask(p) for p in paths]
        if sizes is not None:
            check_mask_sizes(paths, masks, sizes)
    return masks


@contextlib.contextmanager
def _refused():
    """A FitError (bad input, naming what was wrong) raised as the command line's CliError:
    one line on stderr, exit 2."""
    from jaxphong.cli import CliError

    from ._checks import FitError

    try:
        yield
    except FitError as e:
        raise CliError(str(e)) from None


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
