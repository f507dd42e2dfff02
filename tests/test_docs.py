"""The documentation works: the site builds strictly, the tutorials run, the examples are true.

(a) ``mkdocs build --strict`` of the real site, and of a copy with a broken link and a broken
    API reference, which must fail (skipped, with the reason, when mkdocs is not installed:
    ``pip install -e '.[docs]'``);
(b) every tutorial script under ``examples/`` in its short mode (``--quick``), each well under
    60 s on two cores;
(c) the docstring examples of every public module as doctests (those of
    ``tests/test_install.py``'s list run there, not twice);
(d) no page over 500 lines, and docs, benchmarks, tests, examples and package code that speak
    of the package, not of its making (no work-diary words, notes or diary run folders).
"""

from __future__ import annotations

import doctest
import importlib
import importlib.util
import os
import pkgutil
import re
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MKDOCS_PACKAGES = ("mkdocs", "material", "mkdocstrings", "mkdocstrings_handlers.python")


def _missing_docs_packages() -> list[str]:
    missing = []
    for name in MKDOCS_PACKAGES:
        try:
            found = importlib.util.find_spec(name) is not None
        except ModuleNotFoundError:
            found = False
        if not found:
            missing.append(name)
    return missing


needs_mkdocs = pytest.mark.skipif(  # CI installs the docs extra: there a missing one fails
    bool(_missing_docs_packages()) and os.environ.get("CI") != "true",
    reason=f"docs packages not installed ({', '.join(_missing_docs_packages())}): "
    "pip install -e '.[docs]'",
)


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.update(WANDB_MODE="offline", NO_MKDOCS_2_WARNING="1", PYTHONUNBUFFERED="1")
    return env


def _mkdocs_build(cwd: Path, site_dir: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(site_dir)],
        cwd=cwd,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )


# ------------------------------------------------------------------------------ (a) the site
@needs_mkdocs
def test_site_builds_strictly(tmp_path):
    result = _mkdocs_build(ROOT, tmp_path / "site")
    assert result.returncode == 0, result.stdout + result.stderr
    site = tmp_path / "site"
    for page in (
        "index.html",
        "concepts/gdq/index.html",
        "tutorials/custom-loop/index.html",
        "api/objectives/index.html",
    ):
        assert (site / page).is_file(), page
    api = (site / "api/objectives/index.html").read_text()
    assert 'id="torchrl_gdq.objectives.GDQLoss"' in api  # mkdocstrings rendered the class
    tutorial = (site / "tutorials/custom-loop/index.html").read_text()
    assert "GDQLoss(qnet, estimator" in tutorial  # the script itself is included


@needs_mkdocs
def test_broken_link_and_reference_fail_the_build(tmp_path):
    """A copy of the site with one broken page link, anchor and API reference must not build."""
    work = tmp_path / "repo"
    work.mkdir()
    shutil.copy(ROOT / "mkdocs.yml", work / "mkdocs.yml")
    shutil.copytree(ROOT / "docs", work / "docs")
    for name in ("torchrl_gdq", "examples"):
        (work / name).symlink_to(ROOT / name, target_is_directory=True)
    (work / "README.md").symlink_to(ROOT / "README.md")  # the quick start includes its set-up
    with (work / "docs" / "installation.md").open("a") as page:
        page.write(
            "\n[a page](no-such-page.md), [an anchor](index.md#no-such-anchor) and "
            "[an object][torchrl_gdq.objectives.NoSuchLoss].\n"
        )
    result = _mkdocs_build(work, tmp_path / "site")
    out = result.stdout + result.stderr
    assert result.returncode != 0, out
    assert "no-such-page.md" in out
    assert "no-such-anchor" in out
    assert "torchrl_gdq.objectives.NoSuchLoss" in out


# ------------------------------------------------------------------------------ (d) the words
MAX_PAGE_LINES = 500
# the words of a work diary, spelled in two parts so that this file does not match itself
DIARY_WORDS = re.compile(r"\b(" + "ses" + "sion|done" + r"-when)\b", re.IGNORECASE)
# run folders a command of the package writes by default; any other runs/... path is a diary's
OWN_RUN_FOLDERS = re.compile(
    r"runs/(<|`|bench/|custom_map/|compare_qmix/|gdq-n4-|ablation(?![\w-]))"
)
DIARY_FILES = ("DESIGN" + ".md", "TORCHRL-NOTES" + ".md", "gdq-" + "stability")


def _text_files() -> list[Path]:
    """The files the product is made of: docs, benchmarks, tests, examples, package, README.
    ``docs/results/`` holds generated reports, whose provenance section is the report code's."""
    files = [ROOT / "README.md"]
    for top in ("docs", "benchmarks", "tests", "torchrl_gdq", "examples"):
        files += [p for p in (ROOT / top).rglob("*") if p.suffix in (".md", ".py", ".yml", ".yaml")]
    return [p for p in files if "results" not in p.relative_to(ROOT).parts[1:2]]


def test_no_doc_page_is_over_500_lines():
    long = {
        str(p.relative_to(ROOT)): n
        for p in (ROOT / "docs").rglob("*.md")
        if (n := len(p.read_text().splitlines())) > MAX_PAGE_LINES
    }
    assert not long, f"pages over {MAX_PAGE_LINES} lines (split them by topic): {long}"


def test_the_product_speaks_of_itself_not_of_its_making():
    hits = []
    for path in _text_files():
        for number, line in enumerate(path.read_text().splitlines(), 1):
            if DIARY_WORDS.search(line):
                hits.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()}")
    assert not hits, "work-diary words (say what the thing is and does):\n" + "\n".join(hits)


def test_pages_cite_no_notes_and_no_diary_run_folders():
    pages = [
        ROOT / "README.md",
        *(ROOT / "docs").rglob("*.md"),
        *(ROOT / "benchmarks").glob("*.py"),
    ]
    hits = []
    for path in pages:
        if "results" in path.relative_to(ROOT).parts[1:2]:
            continue
        text = path.read_text()
        hits += [f"{path.relative_to(ROOT)}: cites {name}" for name in DIARY_FILES if name in text]
        for match in re.finditer(r"runs/\S*", text):
            if not OWN_RUN_FOLDERS.match(match.group()):
                hits.append(f"{path.relative_to(ROOT)}: {match.group()}")
        hits += [
            f"{path.relative_to(ROOT)}: commit {h}" for h in re.findall(r"`([0-9a-f]{7,40})`", text)
        ]
    assert not hits, "\n".join(hits)


def test_the_diary_check_finds_what_it_must(tmp_path):
    """The checks above could fail: they catch a planted diary line."""
    assert DIARY_WORDS.search("as measured in " + "Ses" + "sion 12")
    assert DIARY_WORDS.search("the " + "done" + "-when is met")
    assert not DIARY_WORDS.search("a sessional worker")
    assert not OWN_RUN_FOLDERS.match("runs/s19/plan.txt") and OWN_RUN_FOLDERS.match("runs/<name>/")


# ------------------------------------------------------------------------------ (b) tutorials
TUTORIALS = {
    "gdq_custom_loop.py": ([], "greedy, after training"),
    "custom_map.py": (["--out", "{tmp}"], "refused as expected"),
    "compare_qmix.py": (["--out", "{tmp}"], "| QMIX eval |"),
    "coop_nav.py": ([], "| greedy, after training |"),
}


@pytest.mark.parametrize("script", sorted(TUTORIALS))
def test_tutorial_runs_in_short_mode(script, tmp_path):
    args, expected = TUTORIALS[script]
    cmd = [sys.executable, str(ROOT / "examples" / script), "--quick"]
    cmd += [a.format(tmp=tmp_path) for a in args]
    result = subprocess.run(
        cmd, cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert expected in result.stdout, result.stdout[-3000:]


@pytest.mark.parametrize("script", ["custom_map.py", "compare_qmix.py"])
def test_tutorial_runs_twice_into_one_output_folder(script, tmp_path):
    """A second run with the same ``--out`` trains into a new run folder instead of being
    refused because the first one holds a run."""
    args, expected = TUTORIALS[script]
    cmd = [sys.executable, str(ROOT / "examples" / script), "--quick"]
    cmd += [a.format(tmp=tmp_path) for a in args]
    for _ in range(2):
        result = subprocess.run(
            cmd, cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=60
        )
        assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    runs = [p for p in tmp_path.iterdir() if (p / "config.yaml").is_file()]
    assert len(runs) == 2 if script == "custom_map.py" else len(runs) == 4, runs


def test_every_tutorial_has_a_page_that_includes_it():
    pages = "".join(p.read_text() for p in (ROOT / "docs" / "tutorials").glob("*.md"))
    for script in TUTORIALS:
        assert f'--8<-- "examples/{script}"' in pages, script


# ------------------------------------------------------------------------------ (c) doctests
def _install_test_modules() -> set[str]:
    """The modules whose doctests ``tests/test_install.py`` already runs."""
    spec = importlib.util.spec_from_file_location("_test_install", ROOT / "tests/test_install.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return set(module.MODULES)


def _public_modules() -> list[str]:
    import torchrl_gdq

    names = ["torchrl_gdq"]
    for info in pkgutil.walk_packages(torchrl_gdq.__path__, "torchrl_gdq."):
        if not any(part.startswith("_") for part in info.name.split(".")):
            names.append(info.name)
    return sorted(names)


DOCTEST_MODULES = [m for m in _public_modules() if m not in _install_test_modules()]
# Modules whose public names all carry examples: a module here with no example at all is a
# regression (a docstring example was lost), not just an undocumented module.
MUST_HAVE_EXAMPLES = {
    "torchrl_gdq.envs.particle",
    "torchrl_gdq.objectives.common",
    "torchrl_gdq.train.builders",
    "torchrl_gdq.train.checkpoint",
    "torchrl_gdq.train.config",
    "torchrl_gdq.train.evaluate",
    "torchrl_gdq.train.logs",
    "torchrl_gdq.train.metrics",
    "torchrl_gdq.train.nstep",
}


def test_doctest_modules_cover_the_documented_ones():
    assert set(DOCTEST_MODULES) >= MUST_HAVE_EXAMPLES


@pytest.mark.parametrize("name", DOCTEST_MODULES)
def test_docstring_examples_run(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # examples that write files write them here
    try:
        importlib.import_module(name)
    except ImportError as err:  # an optional dependency (e.g. an extra) is missing
        pytest.skip(f"{name} does not import: {err}")
    module = sys.modules[name]  # not the attribute: train.evaluate is also a function's name
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples failed in {name}"
    if name in MUST_HAVE_EXAMPLES:
        assert result.attempted > 0, f"{name} has no docstring example"
