"""The README's quick start runs as pasted, and the front page and the documentation keep
their promises (length, set-up commands, the public stages, every exit status, links, no
measurement history, an API reference of every public name)."""

import os
import re
import subprocess
import sys
import textwrap

import fitting
import jaxphong

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
README = os.path.join(ROOT, "README.md")


def _readme() -> str:
    with open(README, encoding="utf-8") as fh:
        return fh.read()


def quick_start_blocks(text: str) -> list[str]:
    """The ```python blocks of the README's "## Quick start" section, in order."""
    section = re.search(r"^## Quick start\n(.*?)(?=^## )", text, re.S | re.M)
    assert section, "README.md has no '## Quick start' section"
    blocks = re.findall(r"^```python\n(.*?)^```", section.group(1), re.S | re.M)
    assert blocks, "the quick start has no python block"
    return blocks


def test_quick_start_runs_as_pasted_and_recovers_the_material(tmp_path):
    # Pasted into a fresh interpreter one block after the other, from another directory;
    # then the values it recovered are checked against the material it rendered.
    check = textwrap.dedent("""
        assert result.ok and result.status == "converged", (result.status, result.warnings)
        true = truth.material
        np.testing.assert_allclose(result.params["material.diffuse"], np.asarray(true.diffuse[:3]), rtol=1e-3)
        np.testing.assert_allclose(result.params["material.specular"], np.asarray(true.specular[:3]), rtol=1e-3)
        np.testing.assert_allclose(result.params["material.shininess"], [float(true.shininess)], rtol=1e-3)
        assert np.all(np.isfinite(np.asarray(grads.material.diffuse)))
        print("QUICK START OK")
    """)
    script = tmp_path / "quick_start.py"
    script.write_text("\n".join(quick_start_blocks(_readme())) + check)
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, cwd=tmp_path,
                       timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.startswith("True converged") and "QUICK START OK" in r.stdout, r.stdout


def test_readme_is_short_and_keeps_its_set_up_commands():
    text = _readme()
    assert len(text.splitlines()) <= 200
    assert "    pip install . && jaxphong demo\n" in text
    assert '    pip install ".[test]" && python -m pytest\n' in text
    assert "## Exit status and limits" in text
    with open(os.path.join(ROOT, ".ci", "run"), encoding="utf-8") as fh:
        assert 'pip install -q ".[test]" && python -m pytest' in fh.read()
    # Nothing of this machine: no absolute paths.
    assert not re.search(r"(?<![\w.])/(work|tmp|home|root)/", text)


def test_readme_quick_start_uses_the_public_stages_and_lists_every_exit_status():
    text = _readme()
    code = "\n".join(quick_start_blocks(text))
    for name in ("jp.load_scene", "jp.render", "jp.visibility_stage", "jp.surface_at", "jp.shade_scene",
                 "fitting.fit"):
        assert name in code, name
    from jaxphong import exit_codes
    section = re.search(r"^## Exit status and limits\n(.*?)(?=^## )", text, re.S | re.M).group(1)
    listed = {int(s) for row in re.findall(r"^\| ([\d, ]+) \|", section, re.M) for s in row.split(",")}
    codes = {v for k, v in vars(exit_codes).items() if k.startswith("EXIT_")}
    assert listed == codes, (sorted(listed), sorted(codes))


# What reads as a measurement's history rather than what the code does now.
_HISTORY = re.compile(r"\b(used to|no longer|any more|once took|before the change|after the change|an earlier "
                      r"(run|version|jaxphong)|fell from|as it did before)\b", re.I)


def test_readme_and_docs_state_no_measurement_history():
    pages = [README] + [os.path.join(ROOT, "docs", f) for f in os.listdir(os.path.join(ROOT, "docs"))
                        if f.endswith(".md")]
    found = []
    for page in pages:
        with open(page, encoding="utf-8") as fh:
            found += [(os.path.relpath(page, ROOT), m.group(0)) for m in _HISTORY.finditer(fh.read())]
    assert not found


def _local_links(path: str) -> list[str]:
    with open(path, encoding="utf-8") as fh:
        text = fh.read()
    text = re.sub(r"^```.*?^```", "", text, flags=re.S | re.M)  # not inside code
    links = re.findall(r"\]\(([^)\s]+)\)", text)
    return [link.split("#")[0] for link in links if not re.match(r"[a-z]+:", link) and link.split("#")[0]]


def test_links_of_readme_and_docs_resolve():
    pages = [README] + [os.path.join(ROOT, "docs", f) for f in os.listdir(os.path.join(ROOT, "docs"))
                        if f.endswith(".md")]
    missing = [(os.path.relpath(page, ROOT), link) for page in pages for link in _local_links(page)
               if not os.path.exists(os.path.join(os.path.dirname(page), link))]
    assert not missing


def _public(module) -> set[str]:
    """The names a package serves (imported when first used: `__all__`), each of which
    resolves."""
    for name in module.__all__:
        getattr(module, name)
    return set(module.__all__)


def test_api_reference_lists_every_public_name():
    api = ""
    for name in ("jaxphong.md", "fitting.md"):
        with open(os.path.join(ROOT, "docs", "api", name), encoding="utf-8") as fh:
            api += fh.read()
    listed = set(re.findall(r"^::: ([\w.]+)$", api, re.M))
    expected = {f"jaxphong.{n}" for n in _public(jaxphong)} | {f"fitting.{n}" for n in _public(fitting)}
    from jaxphong import files  # a public module, documented whole (its members with it)
    expected |= {"jaxphong.files"}
    assert _public(files)
    assert not expected - listed, f"public but not in docs/api/: {sorted(expected - listed)}"
    assert not listed - expected, f"in docs/api/ but not public: {sorted(listed - expected)}"
