"""What several test modules share: tolerances, seeded networks and the files the loaders read."""

from __future__ import annotations

import ast
import inspect
import json
import re
from pathlib import Path

import numpy as np
import torch
from PIL import Image
from torch import nn

from stereo_edu.data.io import write_pfm
from stereo_edu.nn.disparity import disparity_loss
from stereo_edu.nn.images import to_batch
from stereo_edu.nn.network.model import ModelConfig, StereoNet

TIGHT = dict(rtol=1e-7, atol=1e-9)      # float64 references against torch
LOOSE = dict(rtol=1e-4, atol=1e-5)      # float32
DTYPES = [(np.float64, torch.float64, TIGHT), (np.float32, torch.float32, LOOSE)]

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "stereo_edu"


def library_files() -> list[Path]:
    """Every source file of the library."""
    return sorted(PACKAGE.rglob("*.py"))


def module_name(path: Path) -> str:
    """The dotted module name of a library file (a package's ``__init__.py`` is the package)."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def definitions() -> dict[tuple[str, str], ast.AST]:
    """Every top-level function and class of the library, by (module, name)."""
    found = {}
    for p in library_files():
        for node in ast.parse(p.read_text()).body:
            if isinstance(node, ast.FunctionDef | ast.ClassDef):
                found[module_name(p), node.name] = node
    return found


def window_slices(y: int, x: int, r: int, H: int, W: int) -> tuple[slice, slice]:
    """The (2 r + 1)-square window of pixel (y, x), cut at the border of an H x W image."""
    return slice(max(y - r, 0), min(y + r + 1, H)), slice(max(x - r, 0), min(x + r + 1, W))


def random_images(rng, H: int = 5, W: int = 7, C: int = 3) -> list[np.ndarray]:
    """Two random float32 images (H, W, C) in [0, 1]."""
    return [rng.random((H, W, C)).astype(np.float32) for _ in range(2)]


def patchy_image(rng, H: int, W: int) -> np.ndarray:
    """A few colours, two of them within 20/255 of each other: arms and supports of every length."""
    palette = np.array([[0.20, 0.30, 0.40], [0.25, 0.33, 0.42], [0.80, 0.10, 0.50]], np.float32)
    return palette[rng.choice(3, size=(H, W), p=[0.5, 0.35, 0.15])]


def to_tensor(x: np.ndarray, dtype: torch.dtype) -> torch.Tensor:
    """An array as a tensor of ``dtype``."""
    return torch.from_numpy(np.ascontiguousarray(x)).to(dtype)


def randomize(module: nn.Module, rng) -> nn.Module:
    """Seeded random weights and random BN running statistics, so that BN is really tested.

    Conv weights are uniform with variance ``1 / fan_in``, so that activations stay of order 1
    through the 18 layers of the extractor and float32 keeps its digits.
    """
    with torch.no_grad():
        for name, tensor in list(module.named_parameters()) + list(module.named_buffers()):
            if not tensor.is_floating_point():
                continue
            if "running_var" in name or "bn.weight" in name:
                values = rng.uniform(0.5, 1.5, tensor.shape)
            elif tensor.ndim > 1:                                   # a conv weight (out, in, *k)
                values = rng.uniform(-1, 1, tensor.shape) * np.sqrt(3 / np.prod(tensor.shape[1:]))
            else:                                                   # biases, BN beta, running_mean
                values = rng.uniform(-0.5, 0.5, tensor.shape)
            tensor.copy_(torch.from_numpy(values))
    return module.eval()


def state(module: nn.Module) -> dict[str, np.ndarray]:
    """A module's state dict as NumPy arrays."""
    return {k: v.detach().numpy() for k, v in module.state_dict().items()}


def randomize_batch_norms(net: nn.Module, rng) -> nn.Module:
    """Seeded random statistics and affine weights in every batch norm of ``net``, so that the
    references are tested with batch norm doing something."""
    with torch.no_grad():
        for module in net.modules():
            if isinstance(module, nn.BatchNorm2d | nn.BatchNorm3d):
                n = module.num_features
                for tensor, values in ((module.running_mean, rng.normal(0, 0.2, n)),
                                       (module.running_var, rng.uniform(0.3, 2.0, n)),
                                       (module.weight, rng.uniform(0.5, 1.5, n)),
                                       (module.bias, rng.normal(0, 0.2, n))):
                    tensor.copy_(torch.from_numpy(values))
    return net


def random_net(rng, config: ModelConfig, dtype=torch.float64) -> StereoNet:
    """A StereoNet in eval mode: random weights, random batch-norm statistics, a cost with some range.

    Scaling layer 37 and the proposals' last layer spreads the cost over several units, so that
    the disparity varies from pixel to pixel and a wrong step shows in it.
    """
    torch.manual_seed(int(rng.integers(1 << 31)))
    net = StereoNet(config).to(dtype).eval()
    randomize_batch_norms(net, rng)
    with torch.no_grad():
        net.cost_net.layer37.weight.mul_(30)
        if net.aggregation is not None and hasattr(net.aggregation, "proposal"):
            net.aggregation.proposal.conv_g.weight.mul_(10)
    return net


def as_batch(image: np.ndarray) -> torch.Tensor:
    """An (H, W, C) image as a (1, C, H, W) tensor, sharing its dtype."""
    return to_batch(image)                                                            # (1, C, H, W)


def one_training_step(rng, cfg: ModelConfig) -> tuple[StereoNet, dict]:
    """One Adam step of a fresh network on a random batch; returns it and its state before.

    Checks on the way that the loss is finite and positive and that every parameter has a
    finite gradient (a stage cut off from the loss would have none).
    """
    torch.manual_seed(0)
    net = StereoNet(cfg).train()
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-3)
    left, right = torch.rand(2, 2, 3, 16, 24)
    disp_gt = torch.from_numpy(rng.uniform(0, 7, (2, 16, 24)).astype(np.float32))
    disp_gt[:, :4] = float("nan")                                    # pixels without ground truth
    before = {k: v.clone() for k, v in net.state_dict().items()}
    loss = disparity_loss(net(left, right), disp_gt, cfg.max_disp)
    optimizer.zero_grad()
    loss.backward()
    assert torch.isfinite(loss) and loss > 0
    grads = {k: p.grad for k, p in net.named_parameters()}
    assert all(g is not None and torch.isfinite(g).all() for g in grads.values()), \
        [k for k, g in grads.items() if g is None]
    optimizer.step()
    return net, before


def assert_runs_the_network(disp, model, pair):
    """``disp`` (from se.match) is what ``model`` gives on the uint8 ``pair`` scaled to [0, 1]."""
    assert disp.shape == pair[0].shape[:2] and disp.dtype == np.float32 and np.isfinite(disp).all()
    tensors = [to_batch(im) for im in pair]
    with torch.no_grad():
        want = model(*tensors)[0].numpy()
    np.testing.assert_allclose(disp, want, atol=1e-5)
    assert disp.std() > 0.1


def write_scene(folder, rng, H=6, W=9):
    """A random MiddEval3 scene folder (images, PFM ground truth with one inf, mask, calib.txt); its
    ground truth back."""
    folder.mkdir()
    for name in ("im0.png", "im1.png"):
        Image.fromarray(rng.integers(0, 256, (H, W, 3), dtype=np.uint8)).save(folder / name)
    disp = rng.uniform(0, 5, (H, W)).astype(np.float32)
    disp[0, 0] = np.inf
    write_pfm(folder / "disp0GT.pfm", disp)
    mask = np.full((H, W), 255, np.uint8)
    mask[0, 0], mask[1, 1] = 0, 128
    Image.fromarray(mask).save(folder / "mask0nocc.png")
    (folder / "calib.txt").write_text(calib_text(H, W))
    return disp


def calib_text(H: int, W: int) -> str:
    """Motorcycle's calib.txt for an H x W pair: its size, and ndisp below W (ETH3D's files put the width
    there)."""
    calib = CALIB.replace("width=741", f"width={W}").replace("height=497", f"height={H}")
    return calib.replace("ndisp=70", f"ndisp={min(70, W - 1)}")


# A MiddEval3 calib.txt (Motorcycle's).
CALIB = """cam0=[999.421 0 294.182; 0 999.421 252.932; 0 0 1]
cam1=[999.421 0 326.96; 0 999.421 252.932; 0 0 1]
doffs=32.778
baseline=193.001
width=741
height=497
ndisp=70
isint=0
vmin=7
vmax=65
"""


def png_bytes(samples: np.ndarray, colour_type: int) -> bytes:
    """A PNG written by hand (16 bits a sample if ``samples`` is uint16): the layouts Pillow and
    OpenCV cannot write, such as 16-bit grey + alpha (colour type 4)."""
    import struct
    import zlib

    depth = 16 if samples.dtype == np.uint16 else 8
    H, W = samples.shape[:2]
    rows = samples.astype(">u2" if depth == 16 else "u1").reshape(H, -1)
    raw = b"".join(b"\x00" + row.tobytes() for row in rows)

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    header = struct.pack(">IIBBBBB", W, H, depth, colour_type, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(raw))
            + chunk(b"IEND", b""))


def write_image_kind(path, rgb: np.ndarray, kind: str) -> np.ndarray:
    """Write the uint8 or uint16 RGB ``rgb`` as a file of ``kind``; what a reader must return for it.

    kinds: palette (PNG or GIF by suffix), grey-alpha, cmyk (JPEG or TIFF), lab (TIFF), rgb16 (PNG,
    TIFF or PPM), grey-alpha16 (PNG or TIFF), cmyk16 (TIFF), grey16 (PGM).
    """
    import tifffile

    suffix = str(path).rsplit(".", 1)[-1]
    grey = rgb[..., 1]
    if kind == "palette":                       # rgb's colours (256 at most) as a palette
        colours, index = np.unique(rgb.reshape(-1, 3), axis=0, return_inverse=True)
        assert len(colours) <= 256
        im = Image.fromarray(index.reshape(rgb.shape[:2]).astype(np.uint8), "P")
        im.putpalette(colours.astype(np.uint8).ravel().tolist())
        im.save(path)
        return rgb
    if kind == "grey-alpha":
        Image.fromarray(np.stack([grey, np.full_like(grey, 200)], -1), "LA").save(path)
        return np.repeat(grey[..., None], 3, axis=2)
    if kind == "cmyk":
        Image.fromarray(rgb).convert("CMYK").save(path, **({"quality": 100} if suffix == "jpg" else {}))
        return rgb
    if kind == "lab":
        from PIL import ImageCms

        to_lab = ImageCms.buildTransform(ImageCms.createProfile("sRGB"), ImageCms.createProfile("LAB"),
                                         "RGB", "LAB")
        ImageCms.applyTransform(Image.fromarray(rgb), to_lab).save(path)
        return rgb
    if kind == "rgb16" and suffix == "ppm":
        H, W = rgb.shape[:2]
        with open(path, "wb") as f:
            f.write(b"P6\n%d %d\n65535\n" % (W, H) + rgb.astype(">u2").tobytes())
        return rgb
    if kind in ("rgb16", "grey-alpha16", "cmyk16") and suffix == "tif":
        if kind == "rgb16":
            tifffile.imwrite(path, rgb, photometric="rgb")
        elif kind == "cmyk16":
            cmyk = np.concatenate([65535 - rgb, np.zeros_like(rgb[..., :1])], -1)
            tifffile.imwrite(path, cmyk, photometric="separated")
        else:
            tifffile.imwrite(path, np.stack([grey, np.full_like(grey, 9)], -1), photometric="minisblack",
                             extrasamples=["unassalpha"])
            return np.repeat(grey[..., None], 3, axis=2)
        return rgb
    if kind in ("rgb16", "grey-alpha16"):
        ga = np.stack([grey, np.full_like(grey, 9)], -1)
        with open(path, "wb") as f:
            f.write(png_bytes(rgb, 2) if kind == "rgb16" else png_bytes(ga, 4))
        return rgb if kind == "rgb16" else np.repeat(grey[..., None], 3, axis=2)
    if kind == "grey16":
        H, W = grey.shape
        with open(path, "wb") as f:
            f.write(b"P5\n%d %d\n65535\n" % (W, H) + grey.astype(">u2").tobytes())
        return np.repeat(grey[..., None], 3, axis=2)
    raise ValueError(f"unknown kind {kind!r}")


def checked_outputs(notebook: Path) -> str:
    """The text printed by the cells of a chapter that nbval checks (``# NBVAL_CHECK_OUTPUT``)."""
    cells = json.loads(notebook.read_text())["cells"]
    return "\n".join("".join(out.get("text", "")) for c in cells if c["cell_type"] == "code"
                     and "".join(c["source"]).lstrip().startswith("# NBVAL_CHECK_OUTPUT")
                     for out in c.get("outputs", []))


def method_row_problems(row) -> list[str]:
    """What a method's registry row (:class:`stereo_edu.registry.Method`) lacks of CONTRIBUTING's
    recipe: a memory model, a matcher's cost, the contract's signature, a test module beside its
    module, and a checked row printed in each chapter it names.  Empty when it lacks nothing."""
    problems = []
    if row.peak is None:
        problems.append("no peak=(volumes, planes): python bench/memory.py measures it")
    if row.kind == "matcher" and not row.cost:
        problems.append("a matcher without cost=: the command line names the cost it computes")
    params = list(inspect.signature(row.fn).parameters.values())
    first = ["cost", "left", "right"] if row.kind == "aggregation" else ["left", "right", "max_disp"]
    if [p.name for p in params[:3]] != first:
        problems.append(f"its function does not start ({', '.join(first)})")
    if not all(p.kind is p.KEYWORD_ONLY for p in params[3:]):
        problems.append("its options are not keyword-only")
    module = row.fn.__module__.rpartition(".")[2]
    if not (ROOT / "tests" / f"test_{module}.py").is_file():
        problems.append(f"no tests/test_{module}.py beside its module {row.fn.__module__}")
    for chapter in row.chapters:
        notebook = ROOT / "book" / f"{chapter}.ipynb"
        if not notebook.is_file():
            problems.append(f"chapter {chapter!r}: no book/{chapter}.ipynb")
        elif not re.search(rf"(?<![\w+:-]){re.escape(row.name)}(?![\w+:-])", checked_outputs(notebook)):
            problems.append(f"chapter {chapter!r} prints no checked row of it")
    return problems


def check_pool_search_scores(report: dict) -> None:
    """A pool search's JSON (``bench/tune_learned.py``) holds to itself: on each part, for each method,
    every dataset's score is the mean of its pairs' and its ratio that score over SGBM + fill's."""
    import pytest

    for part in ("tune", "held"):
        for method in ("learned", "best-classical", "sgbm-fill"):
            for dataset, scores in report[part][method]["scores"].items():
                metric = next(k for k in scores if k not in ("seconds", "per_pair"))
                assert scores[metric] == pytest.approx(np.mean(scores["per_pair"]))
                base = report[part]["sgbm-fill"]["scores"][dataset][metric]
                assert report[part][method]["ratio"][dataset] == pytest.approx(scores[metric] / base)


def card_score_rows(heading: str, scores: dict, learned: str) -> int:
    """Check the score table of the model card under ``heading`` (data/checkpoints/README.md) against the
    pool search's JSON ``scores``: each row of ``learned`` (its "learned" entry) or `best-classical`, on the
    tuning or held-back part, holds the JSON's values to 2 decimals and ratios to 3.  Returns the rows
    seen."""
    card = (ROOT / "data" / "checkpoints" / "README.md").read_text()
    start = card.index(heading)
    section = card[start:card.index("\n## ", start)]
    names = {learned: "learned", "`best-classical`": "best-classical"}
    parts = {"tuning": "tune", "held back": "held"}
    seen = 0
    for line in section.splitlines():
        cells = [c.strip().replace("*", "") for c in line.strip("|").split("|")]
        if len(cells) != 5 or cells[0] not in parts or cells[1] not in names:
            continue
        entry = scores[parts[cells[0]]][names[cells[1]]]
        columns = [("eth3d", "bad1"), ("middlebury", "bad2"), ("kitti", "d1")]
        for cell, (dataset, metric) in zip(cells[2:], columns, strict=True):
            value, ratio = cell.replace("(", "").replace(")", "").split()
            assert float(value) == round(entry["scores"][dataset][metric], 2), (line, dataset)
            assert float(ratio) == round(entry["ratio"][dataset], 3), (line, dataset)
        seen += 1
    return seen


def check_shipped_small_network(path, load, recipe: dict, monkeypatch) -> dict:
    """A shipped small network (the penalty or the band network) loads with ``weights_only``, in eval mode,
    by the ``recipe`` of its bench script, and holds the history CSV beside it (``NAME_history.csv``),
    whose last row is the recipe's last step within an hour of steps.  Returns the file's entries."""
    import csv
    import io

    calls, real = [], torch.load
    monkeypatch.setattr(torch, "load", lambda *a, **kw: calls.append(kw) or real(*a, **kw))
    net, info = load(path)
    assert calls and all(kw.get("weights_only") is True for kw in calls) and not net.training
    assert {k: info["recipe"][k] for k in recipe} == recipe
    assert info["history"] == path.with_name(f"{path.stem}_history.csv").read_text()
    rows = list(csv.DictReader(io.StringIO(info["history"])))
    assert int(rows[-1]["step"]) == info["recipe"]["steps"]               # the run's last step, no choice
    assert float(rows[-1]["seconds"]) < 60 * 60                            # within an hour of steps
    return {**info, "rows": rows}


def bench_script(name: str):
    """The script ``bench/NAME.py`` as a module, with ``bench/`` on the path while it loads (the scripts
    import their neighbours: ``tune_classical``, ``_timing``)."""
    import importlib.util
    import sys

    bench = str(ROOT / "bench")
    sys.path.insert(0, bench)
    try:
        spec = importlib.util.spec_from_file_location(f"bench_{name}", ROOT / "bench" / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(bench)
    return module
