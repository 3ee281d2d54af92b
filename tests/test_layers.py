"""The import graph of the layers (docs/development.md): the pipeline imports neither the
compile layer nor the file formats, and fitting uses jaxphong's public names only.

Read from the source with `ast` (imports inside functions count too), not by running it.
"""

from __future__ import annotations

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "jaxphong"

# The renderer's pipeline and the types it works on: plain JAX functions and pytrees.
PIPELINE = ("_raster", "_shading", "_lighting", "_render", "_math", "_arrays", "_camera", "_lights", "_mesh",
            "_scene", "_texture")
COMPILE_LAYER = "_compile"
FILE_FORMATS = ("_obj", "_obj_read", "_obj_write", "_texture_file", "_mtl", "_scene_file", "_scene_values",
                "_scene_libraries", "_scene_meshes", "_scene_save", "_io", "files", "cli")


def _imports(path: pathlib.Path, package: str) -> set[str]:
    """Every module `path` imports, as absolute dotted names (`package` is its package)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            out.add(module)
            # `from . import _cache`: the names may be modules themselves.
            out.update(f"{module}.{a.name}" for a in node.names)
    return out


def _jaxphong_modules(imports: set[str]) -> set[str]:
    """The first part under jaxphong of each imported name: "_compile", "_obj", ..."""
    return {name.split(".")[1] for name in imports if name.startswith("jaxphong.") and name.count(".") >= 1}


def test_every_pipeline_module_is_there():
    for name in PIPELINE:
        assert (PACKAGE / f"{name}.py").is_file(), name
    for name in FILE_FORMATS:
        assert (PACKAGE / f"{name}.py").is_file(), name
    assert (PACKAGE / COMPILE_LAYER / "__init__.py").is_file()


def test_the_pipeline_imports_neither_the_compile_layer_nor_the_file_formats():
    for name in PIPELINE:
        used = _jaxphong_modules(_imports(PACKAGE / f"{name}.py", "jaxphong"))
        assert COMPILE_LAYER not in used, f"jaxphong/{name}.py imports the compile layer"
        assert not used & set(FILE_FORMATS), f"jaxphong/{name}.py imports {sorted(used & set(FILE_FORMATS))}"
        assert "fitting" not in {m.split(".")[0] for m in _imports(PACKAGE / f"{name}.py", "jaxphong")}


def test_the_compile_layer_imports_no_file_format_but_writing_its_files():
    for path in (PACKAGE / COMPILE_LAYER).glob("*.py"):
        used = _jaxphong_modules(_imports(path, "jaxphong._compile"))
        assert not used & (set(FILE_FORMATS) - {"_io"}), f"{path.name} imports {sorted(used & set(FILE_FORMATS))}"


def test_jaxphong_does_not_import_fitting():
    for path in PACKAGE.rglob("*.py"):
        package = ".".join(path.relative_to(ROOT).parent.parts)
        assert not any(m == "fitting" or m.startswith("fitting.") for m in _imports(path, package)), path


def test_fitting_imports_only_public_jaxphong_modules():
    for path in (ROOT / "fitting").rglob("*.py"):
        package = ".".join(path.relative_to(ROOT).parent.parts)
        private = sorted(m for m in _imports(path, package)
                         if m.startswith("jaxphong.") and any(part.startswith("_") for part in m.split(".")[1:]))
        assert not private, f"{path.relative_to(ROOT)} imports {private}"


def test_the_checker_sees_a_private_import(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("def f():\n    from jaxphong._compile.kept import kept_call\n    from . import _obj\n")
    imports = _imports(probe, "jaxphong")
    assert {"_compile", "_obj"} <= _jaxphong_modules(imports)


def test_what_the_command_line_checks_before_jax_imports_no_jax():
    # What `jaxphong` reads to refuse bad input before loading JAX (tests/test_quick_answers.py).
    heavy = {"jax", "jaxlib", "equinox", "numpy", "jaxtyping", "optimistix", "lineax", "optax"}
    for name in ("_errors.py", "_limits.py", "_scene_json.py", "_examples.py", "_compile/__init__.py",
                 "_compile/versions.py"):
        package = "jaxphong._compile" if name.startswith("_compile/") else "jaxphong"
        imports = _imports(PACKAGE / name, package)
        assert not {m.split(".")[0] for m in imports} & heavy, name
        assert not [m for m in imports if m.startswith("jaxphong.") and m.split(".")[1] not in
                    ("_errors", "_limits", "_scene_json", "_compile")], name
    # A scene file's values, OBJ, .mtl and texture files, its meshes' arrays and their
    # checks are read in NumPy and Python (`check_scene_file`), no JAX.
    numpy_only = ("_scene_values", "_model_matrix", "_obj_read", "_obj_arrays", "_scene_libraries", "_mtl",
                  "_scene_meshes", "_scene_origin", "_texture_file", "_file_identity", "_io")
    for name in numpy_only:
        imports = _imports(PACKAGE / f"{name}.py", "jaxphong")
        assert not {m.split(".")[0] for m in imports} & (heavy - {"numpy"}), name
        assert not [m for m in imports if m.startswith("jaxphong.") and m.split(".")[1] not in
                    ("_errors", "_limits") + numpy_only], name


def test_what_fit_checks_before_jax_imports_no_jax():
    # fitting's modules that `jaxphong fit`'s checks read before loading JAX: none imports
    # JAX or what imports it; NumPy only inside a function that decodes values
    # (`Encoding.decode`), never at import.
    heavy = {"jax", "jaxlib", "equinox", "jaxtyping", "optimistix", "lineax", "optax", "PIL", "png"}
    allowed = {"_checks", "_names", "_encoding", "_image_kind", "_exit", "_inputs"}
    for name in sorted(allowed):
        path = ROOT / "fitting" / f"{name}.py"
        tree = ast.parse(path.read_text(), str(path))
        top = _imports(path, "fitting") if name != "_inputs" else set()
        assert not {m.split(".")[0] for m in top} & heavy, name
        if name in ("_checks", "_names", "_image_kind"):
            assert "numpy" not in {m.split(".")[0] for m in top}, name
        at_import = {m for node in tree.body if isinstance(node, (ast.Import, ast.ImportFrom))
                     for m in _imports_of(node, "fitting")}
        assert not {m.split(".")[0] for m in at_import} & (heavy | {"numpy"}), name
        assert not [m for m in at_import if m.startswith("fitting.") and m.split(".")[1] not in allowed], name


def test_what_fit_reads_of_scenes_and_targets_before_jax_imports_no_jax():
    # --free against the scenes (`_resolve`: not even NumPy) and the targets' pixels
    # (`_photo`, `_pixels`: NumPy, and the image decoders inside the functions that decode).
    heavy = {"jax", "jaxlib", "equinox", "jaxtyping", "optimistix", "lineax", "optax"}
    for name, allowed in (("_resolve", {"_names"}),
                          ("_pixels", {"_checks"}),
                          ("_photo", {"_checks", "_encoding", "_image_kind", "_pixels"})):
        path = ROOT / "fitting" / f"{name}.py"
        tree = ast.parse(path.read_text(), str(path))
        at_import = {m for node in tree.body if isinstance(node, (ast.Import, ast.ImportFrom))
                     for m in _imports_of(node, "fitting")}
        assert not {m.split(".")[0] for m in at_import} & (heavy | {"jaxphong", "PIL", "png"}), name
        if name == "_resolve":
            assert "numpy" not in {m.split(".")[0] for m in _imports(path, "fitting")}, name
        assert not [m for m in at_import if m.startswith("fitting.") and m.split(".")[1] not in allowed], name


def _imports_of(node, package: str) -> set[str]:
    """The modules one import statement names (as `_imports` reads them)."""
    if isinstance(node, ast.Import):
        return {a.name for a in node.names}
    if node.level:
        module = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1] + ([node.module] if node.module else []))
    else:
        module = node.module or ""
    return {module} | {f"{module}.{a.name}" for a in node.names}
