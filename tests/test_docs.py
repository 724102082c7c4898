"""The documentation in the repository stays true to the code: the scene reference is the schema's,
the design's module map names every module, links into the design land on its sections, and
nothing outside ``docs/`` cites the founding brief, a file outside the repository."""
import re
import subprocess
from pathlib import Path

import pytest

from foam_warp.scene import reference

ROOT = Path(__file__).resolve().parents[1]
DESIGN = ROOT / "docs" / "design.md"
BRIEF = "DESIGN" + ".md"          # spelled apart so that this file does not cite it
TEXT_SUFFIXES = {".py", ".md", ".sh", ".toml", ".cfg", ".txt", ".yaml", ".yml", ".json", ".ini", ""}


def repository_files() -> list[Path]:
    """The files git tracks or would track (not ignored), else every file outside .git."""
    try:
        out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"], cwd=ROOT,
                             capture_output=True, check=True).stdout.decode()
        files = [ROOT / p for p in out.split("\0") if p]
    except (OSError, subprocess.CalledProcessError):
        files = [p for p in ROOT.rglob("*") if ".git" not in p.parts]
    return [p for p in files if p.is_file() and p.suffix in TEXT_SUFFIXES]


def anchors(page: Path) -> set[str]:
    """GitHub's anchors of a markdown page's headings."""
    text = re.sub(r"```.*?```", "", page.read_text(encoding="utf-8"), flags=re.S)
    return {reference.slug(m.group(1)) for m in re.finditer(r"^#{1,6} +(.+?) *$", text, flags=re.M)}


def test_scene_reference_is_current():
    """docs/scenes.md is what foam_warp.scene.reference generates from the schema."""
    assert reference.PAGE.is_file(), "docs/scenes.md is missing: python -m foam_warp.scene.reference --write"
    assert reference.PAGE.read_text(encoding="utf-8") == reference.generate(), (
        "docs/scenes.md is stale: run python -m foam_warp.scene.reference --write")


def test_scene_reference_lists_every_key():
    """Every key of the schema has a row (a check of the generator itself)."""
    page = reference.generate()
    schema = reference.Scene.model_json_schema()
    for name in schema["properties"]:
        assert f"| `{name}` |" in page, name
    for model in ("TimeConfig", "FoamConfig", "MotionConfig", "Keyframe"):
        for name in schema["$defs"][model]["properties"]:
            assert f".{name}` |" in page, (model, name)


def test_design_module_map_names_every_module():
    """Every module of foam_warp/, kernels/, training/ and benchmarks/ has a line in the module map."""
    text = DESIGN.read_text(encoding="utf-8")
    section = text[text.index("## Module map"):text.index("## Input checks")]
    named = set(re.findall(r"`([\w/]+\.(?:py|sh))`", section))
    missing = []
    for package in ("foam_warp", "kernels", "training", "benchmarks"):
        for path in sorted((ROOT / package).rglob("*.py")):
            if path.name == "__init__.py" and package != "foam_warp" or "__pycache__" in path.parts:
                continue
            rel = path.relative_to(ROOT / package).as_posix()
            short = rel.split("/", 1)[1] if package == "foam_warp" and "/" in rel else rel
            if rel not in named and short not in named:
                missing.append(f"{package}/{rel}")
    assert not missing, f"docs/design.md's module map lacks {missing}"


def test_links_into_the_design_land_on_a_section():
    """Every ``docs/design.md#<section>`` (or ``docs/scenes.md``, ``benchmarks/README.md``) cited in
    any file, and every ``[text](page.md#<anchor>)`` or ``[text](#<anchor>)`` link of a markdown
    page, names an existing heading."""
    cache: dict[Path, set[str]] = {}

    def has(page: Path, anchor: str) -> bool:
        if page not in cache:
            cache[page] = anchors(page)
        return anchor in cache[page]

    broken = []
    for path in repository_files():
        rel = path.relative_to(ROOT)
        text = path.read_text(encoding="utf-8", errors="replace")
        for page, anchor in re.findall(r"(docs/design\.md|docs/scenes\.md|benchmarks/README\.md)#([\w-]+)", text):
            if not has(ROOT / page, anchor):
                broken.append(f"{rel}: {page}#{anchor}")
        if path.suffix != ".md":
            continue
        for target, anchor in re.findall(r"\]\(([^()\s#]*)#([^()\s]+)\)", text):
            if target.startswith(("http:", "https:")):
                continue
            page = (path.parent / target).resolve() if target else path
            if page.suffix == ".md" and page.is_file() and not has(page, anchor):
                broken.append(f"{rel}: {target}#{anchor}")
    assert not broken, broken


def test_nothing_cites_the_founding_brief_outside_docs():
    """Code and pages cite docs/design.md, never the founding brief that lives outside the repository."""
    citing = []
    for path in repository_files():
        rel = path.relative_to(ROOT)
        if rel.parts[0] == "docs" or path == Path(__file__).resolve():
            continue
        if BRIEF in path.read_text(encoding="utf-8", errors="replace"):
            citing.append(str(rel))
    assert not citing, f"these files cite {BRIEF}; cite docs/design.md instead: {citing}"
