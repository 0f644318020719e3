"""The README is a landing page: short, every path it names exists, its claims held to the data, and no
file of the project narrates how the project was made."""

from __future__ import annotations

import json
import re
from pathlib import Path

import stereo_edu as se

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()

#: Words and tokens of a project's own history: tracker and work-session words, numbered stops or runs,
#: and commit hashes (7-12 hex digits with a letter and a digit, not a float's mantissa).
NARRATION = [re.compile(r"\b(issues?|sessions?)\b", re.I), re.compile(r"\bstop \d+\b"),
             re.compile(r"\brun #\d+\b")]
TEXT_SUFFIXES = {".md", ".py", ".cff", ".yml", ".toml", ".txt", ".cfg", ".in"}
COMMIT = re.compile(r"(?<![\w.])(?=[0-9a-f]*\d)(?=[0-9a-f]*[a-f])[0-9a-f]{7,12}(?![\w+-])")


def project_texts():
    """(path, text) of every text file of the project: docs, code, chapters (their cells' sources)."""
    skip = {".git", ".venv", "build", "runs", "__pycache__"}
    for path in sorted(ROOT.rglob("*")):
        if skip & set(path.relative_to(ROOT).parts) or ".egg-info" in str(path) or not path.is_file():
            continue
        if path.suffix == ".ipynb":
            cells = json.loads(path.read_text())["cells"]
            yield path, "\n".join("".join(c["source"]) for c in cells)
        elif path.suffix in TEXT_SUFFIXES or path.name == "run":
            yield path, path.read_text(errors="replace")


def test_the_readme_is_a_landing_page():
    assert len(README.splitlines()) <= 170
    assert "../shared" not in README                       # a cloner has no such folder
    for target in re.findall(r"\]\(([^)#]+)\)", README):   # every link and image is in the clone
        if not target.startswith("http"):
            assert (ROOT / target).exists(), target


def test_the_readme_gives_the_two_commands_and_the_book():
    assert "make demo" in README and "make test" in README and "make lab" in README
    makefile = (ROOT / "Makefile").read_text()
    assert all(re.search(rf"^{t}:", makefile, re.M) for t in ("demo", "test", "lab", "book"))


def test_the_readmes_python_runs_as_written(tmp_path, monkeypatch):
    """A newcomer copies the README's Python block: it runs, in a folder of its own (it writes kitti.png)."""
    monkeypatch.chdir(tmp_path)
    code = re.search(r"```python\n(.*?)```", README, re.S).group(1)
    scope: dict = {}
    exec(compile(code, "README.md", "exec"), scope)
    assert scope["disp"].shape == scope["s"].disp_gt.shape
    assert (tmp_path / "kitti.png").stat().st_size > 10_000


def test_the_methods_table_names_every_method():
    table = README[README.index("| method | family |"):]
    table = table[:table.index("\n\n")]
    named = set(re.findall(r"`([a-z0-9+:-]+)`", table))
    named |= {f"best-classical{p}" for p in re.findall(r"`(:[a-z0-9]+)`", table)}
    assert set(se.methods()) <= named, sorted(set(se.methods()) - named)


def test_the_readmes_summary_holds_to_the_files():
    """"best-classical has fewer bad pixels than SGBM + fill on all three held-back datasets, and
    best-learned fewer still on all three", with the ratios it gives."""
    tune = json.loads((ROOT / "data/presets/tune_classical.json").read_text())
    assert all(r < 1 for r in tune["chosen"]["best-classical"]["held_ratio"].values())
    band = json.loads((ROOT / "data/checkpoints/band.json").read_text())["held"]
    datasets = ("eth3d", "middlebury", "kitti")
    assert all(band["learned"]["ratio"][d] < band["best-classical"]["ratio"][d] for d in datasets)
    summary = README[README.index("## Where the results live"):README.index("## Layout")]
    for method in ("learned", "best-classical"):
        assert ", ".join(f"{band[method]['ratio'][d]:.3f}" for d in datasets[:2]) in summary
        assert f"and {band[method]['ratio']['kitti']:.3f}" in summary


def test_the_results_page_reads_every_measurement_file():
    page = json.loads((ROOT / "book/results.ipynb").read_text())
    code = "\n".join("".join(c["source"]) for c in page["cells"] if c["cell_type"] == "code")
    for path in sorted((ROOT / "data").rglob("*.json")):
        assert f'load("{path.relative_to(ROOT / "data").as_posix()}")' in code, path
    tables = [c for c in page["cells"] if c["cell_type"] == "code" and "table(" in "".join(c["source"])]
    assert all("".join(c["source"]).startswith("# NBVAL_CHECK_OUTPUT") for c in tables[1:])


def test_no_file_narrates_the_projects_making():
    found = []
    for path, text in project_texts():
        if path == Path(__file__):
            continue
        for pattern in NARRATION + ([COMMIT] if path.suffix in {".md", ".ipynb"} else []):
            found += [f"{path.relative_to(ROOT)}: {m.group(0)!r}" for m in pattern.finditer(text)]
    assert not found, found[:20]


def test_the_narration_patterns_see_what_they_should():
    assert NARRATION[0].search("as the issue asked") and NARRATION[0].search("across Sessions")
    assert COMMIT.search("the library at 51e0016 (the last commit)") and COMMIT.search("at ab12cd3,")
    assert not COMMIT.search("7.215377e+02") and not COMMIT.search("a" * 64)
