"""What CONTRIBUTING.md promises, each held by a test here or in ``tests/test_layout.py``.

Read from the source where a rule is about the source (the layers, the validators, the docstrings),
from the tables where it is about the tables (costs, aggregations, filters, ``impl``), and from the
chapters and the Makefile where it is about them.
"""

from __future__ import annotations

import ast
import inspect
import json
import re
from pathlib import Path

import numpy as np
import pytest

import stereo_edu as se
from stereo_edu import checks
from stereo_edu.nn.network import model as nn_model
from stereo_edu.ref import impl
from stereo_edu.ref.classical import aggregate
from stereo_edu.ref.cost import COSTS, INVALID
from stereo_edu.ref.disparity import wta
from stereo_edu.ref.network import model as ref_model
from tests.helpers import definitions, library_files, module_name

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "stereo_edu"
PAGE = (ROOT / "CONTRIBUTING.md").read_text()
BOOK = ROOT / "book"
CHAPTERS = sorted(BOOK.glob("[0-9][0-9]*_*.ipynb"))





def section(title: str) -> str:
    """The text of the page's section ``## title``, up to the next one."""
    return PAGE.split(f"## {title}\n", 1)[1].split("\n## ", 1)[0]


# The validators -----------------------------------------------------------------------------------

#: The functions of checks that are no validator of one argument: helpers that raise nothing, and the
#: checks of a stage's several inputs, which take them by the names of the stage's parameters.
NOT_ONE_ARGUMENT = {"describe", "finite", "work_dtype", "made_here", "check_pair", "check_cost_images"}

#: Validators in the order (value, name), as the page says: stereo_edu/viz.py, which is not to change
#: here, calls them so, positionally (``as_image(left, "left")``, ``check_disp(disp_gt, "disp_gt")``).
VALUE_FIRST = {"as_image", "check_disp"}


def test_the_validators_of_checks_take_name_then_value():
    public = [n for n in checks.__all__ if inspect.isfunction(getattr(checks, n))]
    assert set(public) >= NOT_ONE_ARGUMENT | VALUE_FIRST
    text = " ".join(section("The layers, and what each may import").split())
    assert all(f"`{name}(" in text for name in VALUE_FIRST)
    wrong = {}
    for name in sorted(set(public) - NOT_ONE_ARGUMENT - VALUE_FIRST):
        params = list(inspect.signature(getattr(checks, name)).parameters.values())[:2]
        if [p.name for p in params] != ["name", "value"] or any(p.kind is not p.POSITIONAL_OR_KEYWORD
                                                                for p in params):
            wrong[name] = [p.name for p in params]
    assert not wrong, f"validators whose first two parameters are not (name, value): {wrong}"


def raises(node: ast.FunctionDef) -> bool:
    return any(isinstance(n, ast.Raise) for n in ast.walk(node))


def test_the_helpers_that_take_no_name_raise_nothing():
    """So a check that raises is a validator, held to (name, value) above."""
    defs = definitions()
    helpers = ("describe", "finite", "work_dtype", "made_here")
    assert [n for n in helpers if raises(defs["stereo_edu.checks", n])] == []


@pytest.mark.parametrize("call, match", [
    (lambda: checks.check_max_disp("max_disp", 0, 5), "max_disp must be in 1..5"),
    (lambda: checks.check_volume("x", np.zeros((2, 3))), r"x must be a \(D, H, W\) array"),
    (lambda: checks.check_mask("valid", np.zeros((2, 3)), (2, 3)), "valid must be a boolean array"),
    (lambda: checks.check_radius("radius", 3, (3, 5)), "radius must be a positive integer smaller"),
    (lambda: checks.existing_file("left", 3), r"left must be a file name \(str or Path\)"),
    (lambda: checks.check_int("radius", 0, 1, 20, "an integer in 1..20"), "radius must be an integer in 1"),
])
def test_a_validator_names_the_argument_it_is_given(call, match):
    with pytest.raises(ValueError, match=match):
        call()


# impl= --------------------------------------------------------------------------------------------

def constants_by_name() -> dict[str, list[str]]:
    """Every public upper-case name assigned at the top of a library module: name -> modules."""
    found: dict[str, list[str]] = {}
    for p in library_files():
        for node in ast.parse(p.read_text()).body:
            targets = (node.targets if isinstance(node, ast.Assign)
                       else [node.target] if isinstance(node, ast.AnnAssign) else [])
            for t in targets:
                for n in [t] if isinstance(t, ast.Name) else getattr(t, "elts", []):
                    if isinstance(n, ast.Name) and n.id.isupper() and not n.id.startswith("_"):
                        found.setdefault(n.id, []).append(module_name(p))
    return found


def test_one_name_one_meaning():
    # A table's name says which table: the network's costs are NETWORK_COSTS beside the classical
    # COSTS, SGM's implementations SGM_IMPLS beside impl.IMPLS.  Only twins share a name.
    def twins(modules):
        return len({m.replace(".nn.", ".ref.") for m in modules}) == 1 and len(modules) == 2

    shared = {k: v for k, v in constants_by_name().items() if len(v) > 1 and not twins(v)}
    assert not shared, shared


def test_the_impl_vocabulary():
    from stereo_edu.ref.classical import bilateral, box, guided, sgm

    assert impl.IMPLS == ("auto", "compiled", "numpy")
    assert guided.GUIDED_IMPLS == sgm.SGM_IMPLS == ("auto", "compiled", "fast", "plain")
    assert box.BOX_IMPLS == ("integral", "running", "opencv")
    with pytest.raises(ValueError, match="impl must be 'tiled' or 'plain'"):
        bilateral.bilateral(np.zeros((2, 5, 7)), np.zeros((5, 7)), impl="numpy")
    text = " ".join(section("The layers, and what each may import").split())
    for values in ('`"auto" | "compiled" | "numpy"`', '`"fast"` and `"plain"`', '`"tiled"` and `"plain"`',
                   '`"integral"`, `"running"` and `"opencv"`'):
        assert values in text, values


def impl_values(fn) -> set[str]:
    """The values an ``impl : {...}`` line of ``fn``'s docstring names."""
    line = re.search(r"^\s*impl : \{([^}]*)\}", inspect.getdoc(fn) or "", re.M)
    return set(re.findall(r'"([^"]+)"', line.group(1))) if line else set()


def ref_functions_with_impl():
    import importlib

    for p in sorted((PACKAGE / "ref").glob("*.py")) + sorted((PACKAGE / "ref").glob("[!_]*/*.py")):
        module = importlib.import_module(module_name(p))
        for name in getattr(module, "__all__", []):
            fn = getattr(module, name)
            if inspect.isfunction(fn) and fn.__module__ == module.__name__ \
                    and "impl" in inspect.signature(fn).parameters:
                yield f"{module.__name__}.{name}", fn


#: The stages whose ``impl`` names NumPy variants, as the page lists them.
VARIANTS = {"stereo_edu.ref.classical.guided.guided": {"auto", "compiled", "fast", "plain"},
            "stereo_edu.ref.classical.sgm.sgm": {"auto", "compiled", "fast", "plain"},
            "stereo_edu.ref.classical.bilateral.bilateral": {"tiled", "plain"},
            "stereo_edu.ref.classical.box.box": {"integral", "running", "opencv"},
            "stereo_edu.ref.classical.box.box_sum": {"integral", "running", "opencv"}}


def test_every_impl_of_ref_says_the_values_of_the_vocabulary():
    """A stage's numpydoc docstring names its values (a helper's one-line docstring has no Parameters
    section to name them in), and its default is ``"auto"`` where it has a compiled twin."""
    found = dict(ref_functions_with_impl())
    assert set(VARIANTS) <= set(found)
    wrong = {name: impl_values(fn) for name, fn in found.items()
             if impl_values(fn) != VARIANTS.get(name, set(impl.IMPLS))
             and (impl_values(fn) or "Parameters\n" in inspect.getdoc(fn))}
    assert not wrong, f"impl values other than the vocabulary's: {wrong}"
    for name, fn in found.items():
        default = inspect.signature(fn).parameters["impl"].default
        values = VARIANTS.get(name, set(impl.IMPLS))
        assert default in values and (default == "auto" or "auto" not in values), (name, default)


# Tests --------------------------------------------------------------------------------------------

#: Library modules tested in the test module of another, which uses them or which they serve.
TESTED_WITH = {
    "__main__": "test_bad_inputs",         # python -m stereo_edu: the command, run as a process
    "impl": "test_sgm",                    # the impl vocabulary, with each stage's compiled twin
    "opencv_env": "test_bad_inputs",       # the OpenCV environment check, with the command's refusals
    "paths": "test_wheel",                 # where the data lies, installed or in a clone
    "refine": "test_disparity",            # refinements of a disparity map, with the disparity stage
    "stereo_sample": "test_samples",       # the sample record, with the samples that make it
    "submit": "test_predict",              # the benchmark submission folders, with predict
    # the parts of stereo_edu.train, with the runs that use them all
    "config": "test_train",                # TrainConfig and the option lists
    "data": "test_train",                  # the batches, the jitter, the held-out pairs
    "folder": "test_train_guards",         # the run folder's checks and lock
    "interpolation": "test_train",         # the weights of two networks, blended
    "loop": "test_train",                  # train, its checkpoints and resume
    "step": "test_train",                  # one optimiser step
    "validation": "test_train",            # predict and validate
    # the parts of stereo_edu.cli, with the command
    "matching": "test_cli",                # match, eval, predict
    "outputs": "test_cli",                 # what the commands write, checked before any work
    "pairs": "test_cli",                   # download, rectify
    "parser": "test_cli",                  # the parser and main
    "show": "test_cli",                    # compare, demo, list
    "training": "test_cli",                # train, interpolate
}


def test_every_library_module_has_its_test_module():
    tests = {p.stem for p in (ROOT / "tests").glob("test_*.py")}
    stems = {p.stem for p in library_files() if p.stem != "__init__"}
    missing = sorted(s for s in stems if f"test_{s}" not in tests and s not in TESTED_WITH)
    assert not missing, f"library modules with no tests/test_<module>.py: {missing}"
    assert {s for s in TESTED_WITH if f"test_{s}" in tests} == set(), "a module of TESTED_WITH has its own"
    assert set(TESTED_WITH.values()) <= tests


def test_timings_are_never_taken_in_a_unit_test():
    found = [f"{p.name}:{node.lineno}" for p in sorted((ROOT / "tests").glob("*.py"))
             for node in ast.walk(ast.parse(p.read_text()))
             if isinstance(node, ast.Attribute) and node.attr in ("perf_counter", "process_time", "timeit")]
    assert not found, f"a test times code: {found}"


# Docstrings ---------------------------------------------------------------------------------------

#: A duration (``12 ms``, ``3.5 s``, ``2 min``) or a speed factor (``5x faster``, ``0.6x the time``,
#: ``3 times slower``).  ``3x3``, ``64x160`` and ``1x1x1`` are shapes: a factor stands alone.
TIMING = re.compile(r"\b\d+(\.\d+)? ?(ns|us|µs|ms|s|sec|secs|seconds?|min|minutes?|hours?)\b(?![-.]\w)"
                    r"|\b\d+(\.\d+)?x(?![\dx])\b"
                    r"|\b\d+(\.\d+)? times (faster|slower|quicker|the time)\b"
                    r"|\b(faster|slower) by\b|\btwice the time\b|\bhalf the time\b", re.I)


def docstrings(path: Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            doc = ast.get_docstring(node, clean=False)
            if doc:
                yield getattr(node, "name", "module"), getattr(node, "lineno", 1), doc


#: Durations a docstring quotes from the paper's text, which are no timing of this code.
QUOTED = {("stereo_edu/train/__init__.py", "23 hours")}          # the paper's training time on Scene Flow


def test_no_docstring_quotes_a_timing():
    found = [f"{p.relative_to(ROOT)}:{line} {name}: {m.group(0)!r}" for p in library_files()
             for name, line, doc in docstrings(p) for m in TIMING.finditer(doc)
             if (str(p.relative_to(ROOT)), m.group(0)) not in QUOTED]
    assert not found, "timings belong in bench/ and the README, not in docstrings:\n" + "\n".join(found)


@pytest.mark.parametrize("text, timing", [
    ("runs 1.3x faster", True), ("takes 0.6x the time", True), ("in 12 ms", True), ("3.5 s a step", True),
    ("2 times faster", True), ("twice the time of one plane", True), ("80x faster on a CPU", True),
    ("a 3x3 window", False), ("a 3x3x3 filter", False), ("crops of 64x160", False), ("1x1x1 kernel", False),
    ("2 s.t. x", False), ("the 8 s-shaped paths", False), ("G = 4 proposals", False), ("D = 64", False),
])
def test_the_timing_pattern(text, timing):
    assert bool(TIMING.search(text)) is timing


# A new cost ---------------------------------------------------------------------------------------

def test_the_cost_table_is_what_the_registry_serves():
    assert se.registry.costs() == list(COSTS)
    for name, fn in COSTS.items():
        assert se.registry.get_cost(name) is fn


@pytest.mark.parametrize("name", list(COSTS))
def test_every_cost_of_the_table_keeps_the_contract(rng, name):
    fn = COSTS[name]
    params = list(inspect.signature(fn).parameters.values())
    assert [p.name for p in params[:3]] == ["left", "right", "max_disp"]
    assert all(p.kind is p.KEYWORD_ONLY for p in params[3:]), "options are keyword-only"
    right = rng.random((11, 24, 3)).astype(np.float32)
    left = np.roll(right, 2, axis=1)                                     # left[x] = right[x - 2]
    cost = fn(left, right, 5)
    assert cost.shape == (5, 11, 24)
    for d in range(1, 5):
        np.testing.assert_array_equal(cost[d, :, :d], INVALID)           # no match where x - d < 0
    np.testing.assert_array_equal(wta(cost)[3:-3, 6:-3], 2)              # lower is better
    with pytest.raises(ValueError, match="left and right must have the same shape"):
        fn(left, right[:, :-1], 5)                                       # checks.check_pair


# A new classical aggregation ------------------------------------------------------------------------

#: The methods that compute in float32 whatever the cost's dtype, as the page names them.
FLOAT32_ALWAYS = {"bilateral", "cross", "cross-sgm", "cross-scanline"}


TOY = '''
import numpy as np
from stereo_edu.checks import check_cost_images, check_int


def halfway(cost, left, right=None, *, radius: int = 1):
    """The mean of each cost and its horizontal neighbours within ``radius``: a toy window."""
    cost, left, right = check_cost_images(cost, left, right)
    radius = check_int("radius", radius, 1, 20, "an integer in 1..20")
    padded = np.pad(cost, ((0, 0), (0, 0), (radius, radius)), mode="edge")
    window = [padded[:, :, k:k + cost.shape[2]] for k in range(2 * radius + 1)]
    return (sum(window) / len(window)).astype(cost.dtype)
'''


def test_the_pages_recipe_adds_a_classical_aggregation_with_its_module_its_row_and_its_test(
        tmp_path, monkeypatch, rng, capsys):
    """CONTRIBUTING's three steps on a toy window, in a scratch package: once its module and its row
    exist, se.match, the command line, the memory check and the memory test's list serve it, and the
    row lacks nothing the project reads (its test module is the third step)."""
    from stereo_edu import memory, registry
    from stereo_edu.cli import main
    from tests.helpers import method_row_problems

    (tmp_path / "toy_pkg").mkdir()
    (tmp_path / "toy_pkg" / "__init__.py").write_text("")
    (tmp_path / "toy_pkg" / "halfway.py").write_text(TOY)                              # 1. its module
    monkeypatch.syspath_prepend(str(tmp_path))
    from toy_pkg.halfway import halfway
    row = aggregate.Aggregation(halfway, peak=(2.0, 8), probe={}, chapters=())           # 2. its row
    registry.register_aggregation("halfway", peak=row.peak, probe=row.probe, chapters=row.chapters)(row.fn)
    try:
        assert method_row_problems(registry.method_row("halfway")) == [
            "no tests/test_halfway.py beside its module toy_pkg.halfway"]                  # 3. its test
        right = rng.random((9, 24, 3)).astype(np.float32)
        left = np.roll(right, 2, axis=1)
        assert np.all(se.match(left, right, 4, method="halfway", cost="census")[2:-2, 6:-2] == 2)
        assert memory.match_bytes("halfway", 9, 24, 4) == memory.match_bytes("box", 9, 24, 4)
        assert "halfway" in [r.name for r in registry.rows() if r.measured == "traced"]   # the memory test's
        assert main(["list"]) == 0 and "halfway" in capsys.readouterr().out
    finally:
        registry.unregister_method("halfway")


@pytest.mark.parametrize("name", list(aggregate.METHODS))
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_every_aggregation_of_the_table_returns_the_dtype_the_page_gives(rng, name, dtype):
    left, right = rng.random((12, 14, 3)).astype(np.float32), rng.random((12, 14, 3)).astype(np.float32)
    got = aggregate.METHODS[name].fn(rng.random((5, 12, 14)).astype(dtype), left, right)
    expected = np.float32 if name in FLOAT32_ALWAYS or dtype == np.float32 else np.float64
    assert got.shape == (5, 12, 14) and got.dtype == expected
    if inspect.signature(aggregate.METHODS[name].fn).parameters["left"].default is None:
        return                                                       # it aggregates without the images
    with pytest.raises(ValueError, match=r"left has size \(12, 13\) but cost has \(H, W\) = \(12, 14\)"):
        aggregate.METHODS[name].fn(rng.random((5, 12, 14)).astype(dtype), left[:, :-1])


def test_the_page_names_the_float32_methods():
    text = " ".join(section("A new classical aggregation").split())
    for name in sorted(FLOAT32_ALWAYS):
        assert f"`{name}`" in text, name


def test_the_filters_a_network_trains_through_are_one_table_in_both_twins():
    assert list(ref_model.FILTERS) == list(nn_model.FILTERS)
    assert set(ref_model.FILTERS) - {"none"} <= set(aggregate.METHODS)
    assert set(ref_model.FILTERS) <= set(ref_model.NETWORK_AGGREGATIONS)
    for name in ref_model.FILTERS:
        assert ref_model.ModelConfig(aggregation=name).aggregation == name
    tree = ast.parse((ROOT / "bench" / "figure1.py").read_text())
    variants = next(ast.literal_eval(n.value) for n in tree.body if isinstance(n, ast.Assign)
                    and [getattr(x, "id", None) for x in n.targets] == ["VARIANTS"])
    assert set(ref_model.FILTERS) <= {fields["aggregation"] for fields, _ in variants.values()}
    every = '@pytest.mark.parametrize("aggregation", NETWORK_AGGREGATIONS)'
    assert every in (ROOT / "tests" / "test_model.py").read_text()


# A new chapter ------------------------------------------------------------------------------------

def code_of(chapter: Path) -> list[str]:
    cells = json.loads(chapter.read_text())["cells"]
    return ["".join(c["source"]) for c in cells if c["cell_type"] == "code"]


@pytest.mark.parametrize("chapter", CHAPTERS, ids=lambda p: p.stem)
def test_every_chapter_keeps_the_contract(chapter):
    cells = json.loads(chapter.read_text())["cells"]
    code = [c for c in cells if c["cell_type"] == "code"]
    source = "\n".join("".join(c["source"]) for c in code)
    assert re.search(r"^(import stereo_edu|from stereo_edu)", source, re.M), "imports the library"
    assert "# NBVAL_CHECK_OUTPUT" in source, "marks the numbers a reader should see"
    assert sum(bool(c.get("outputs")) for c in code) >= len(code) // 2, "stores its outputs"
    assert not re.search(r"default_rng\(\s*\)|np\.random\.(seed|rand|randn|randint|random|normal|uniform)\(",
                         source), "fixes its seeds"
    if re.search(r"torch\.(rand|randn|randint|randperm)\(", source):
        assert "torch.manual_seed(" in source, "fixes torch's seed"
    number = chapter.stem.split("_")[0]
    assert f"(book/{chapter.name})" in (ROOT / "README.md").read_text(), "in the README's chapter table"
    assert f"file: {chapter.stem}\n" in (BOOK / "_toc.yml").read_text(), "in the site's table of contents"
    index = "\n".join("".join(c["source"]) for c in json.loads((BOOK / "index.ipynb").read_text())["cells"])
    assert re.search(rf"\b{number}\b", index), "in the preface"


# The checks ---------------------------------------------------------------------------------------

def recipe(target: str) -> str:
    """The line of ``target:`` and its commands in the Makefile."""
    text = (ROOT / "Makefile").read_text()
    return re.search(rf"^{target}:.*\n(?:\t.*\n)*", text, re.M).group(0)


def test_make_test_is_ruff_pytest_with_doctests_the_import_rules_and_every_chapter():
    test = recipe("test")
    assert test.startswith("test: lint") and "--nbval" in test
    assert all(f" {where}" in test for where in ("tests", "stereo_edu", "book"))
    assert "ruff check stereo_edu tests bench" in recipe("lint")
    pyproject = (ROOT / "pyproject.toml").read_text()
    assert "--doctest-modules" in pyproject and "line-length = 110" in pyproject
    assert (ROOT / "tests" / "test_layout.py").is_file()


def test_make_test_runs_the_files_on_both_cores_at_one_thread_each():
    """A chapter's cells share one kernel (a file to a worker); the workers do not oversubscribe the cores."""
    makefile = (ROOT / "Makefile").read_text()
    assert re.search(r"^PARALLEL := -n \$\(JOBS\) --dist loadfile$", makefile, re.M)
    assert re.search(r"^JOBS \?= 2$", makefile, re.M)
    assert all("$(ONE_THREAD) $(PY) -m pytest $(PARALLEL)" in recipe(t) for t in ("test", "quick"))
    one = re.search(r"^ONE_THREAD := (.*)$", makefile, re.M).group(1).split()
    assert {"OMP_NUM_THREADS=1", "NUMBA_NUM_THREADS=1"} <= set(one)
    assert "pytest-xdist" in (ROOT / "pyproject.toml").read_text()


def test_make_quick_is_the_unit_tests_without_the_slow_ones():
    quick = recipe("quick")
    assert "-m 'not slow'" in quick and "--ignore=tests/test_book.py" in quick
    assert "--ignore=tests/test_wheel.py" in quick and "book" not in quick.replace("test_book", "")
    assert "quick" in re.search(r"^\.PHONY:.*$", (ROOT / "Makefile").read_text(), re.M).group(0)
    assert "make quick" in section("The checks")


def test_the_slow_table_names_tests_that_exist():
    from tests.conftest import EVERY_TEST, SLOW, SLOW_FIXTURES

    fixtures = "\n".join(p.read_text() for p in (ROOT / "tests").glob("*.py"))
    assert all(re.search(rf"^def {name}\(", fixtures, re.M) for name in SLOW_FIXTURES)

    for file, names in SLOW.items():
        path = ROOT / "tests" / file
        assert path.is_file(), file
        if names != EVERY_TEST:
            tree = ast.parse(path.read_text())
            defined = {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}
            assert names <= defined, f"{file}: no test {sorted(names - defined)}"


def test_every_public_function_of_three_or_more_parameters_documents_them():
    missing = []
    for p in library_files():
        tree = ast.parse(p.read_text())
        public = next((set(ast.literal_eval(n.value)) for n in tree.body if isinstance(n, ast.Assign)
                       and any(getattr(t, "id", None) == "__all__" for t in n.targets)), None)
        for node in tree.body:
            if (isinstance(node, ast.FunctionDef) and not node.name.startswith("_")
                    and (public is None or node.name in public)):
                a = node.args
                if (len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs) >= 3
                        and "Parameters\n" not in (ast.get_docstring(node) or "")):
                    missing.append(f"{module_name(p)}.{node.name}")
    assert not missing, missing
