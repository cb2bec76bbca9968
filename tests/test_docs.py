"""The README and docs/: every documented command runs, the results block is what the artifacts
give, and the text speaks of the project only.

Documented commands are the lines of the ```bash blocks of README.md and docs/**/*.md. Each runs in
a scratch copy of the repository (the checkout's .venv linked in), in the order the page gives
them, with the small settings of the stage tests added (so `make reproduce` takes a minute, not
ten) and every `/tmp/...` path moved into the test's folder. The full-size runs are
`@pytest.mark.slow`; the regular suite checks that each command is well formed: its config
composes, its make target exists, its options parse.
"""

from __future__ import annotations

import csv
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from test_stages import REPO, TINY, run_stage

PAGES = [REPO / "README.md", *sorted((REPO / "docs").rglob("*.md"))]
#: Commands the full-size run leaves out, and why (their config is still composed, their target
#: still checked, in the regular suite).
NOT_RUN = {
    "make test": "is the suite that runs this test",
    ".venv/bin/python -m stages.reproduce -m study=noise hydra/launcher=slurm hydra.launcher.partition=cpu "
    "hydra.launcher.timeout_min=20 hydra.launcher.mem_gb=4": "submits to a SLURM cluster",
}
#: Stage entry points configured by Hydra (they take the small settings as overrides).
HYDRA_STAGES = {"simulate", "lift", "identify", "design", "evaluate", "reproduce", "lofo", "stress"}
#: make targets that run Hydra stages (their ARGS take the small settings).
HYDRA_TARGETS = {"reproduce", "simulate", "lift", "identify", "design", "evaluate", "lofo", "stress"}
#: The stress scenarios' small settings (as in tests/test_stress.py), added for the stress stage.
STRESS = ["stress.fast.n_flights=2", "stress.fast.duration=1.0", "stress.fast.score_after=0.2",
          "stress.hover.n_trials=3", "stress.hover.duration=1.0", "stress.mismatch.flights.n_flights=2",
          "stress.mismatch.flights.duration=1.0", "stress.mismatch.flights.score_after=0.2",
          "stress.mismatch.hover.n_trials=2", "stress.mismatch.hover.duration=1.0"]
BANNED = re.compile(r"\bissues? \d+|\bissue's\b|\bbranch(es)?\b|\brounds? of work\b|\bthis round\b|"
                    r"\bprevious round\b|\bbefore merging\b|`[0-9a-f]{7,40}`")


def documented_commands(page: Path) -> list[str]:
    """The command lines of ``page``'s bash blocks (continuations joined, comment lines left out)."""
    commands, block, pending = [], False, ""
    for line in page.read_text().splitlines():
        if line.startswith("```"):
            block = line.strip() in ("```bash", "```sh") if not block else False
            continue
        if not block or not line.strip() or line.lstrip().startswith("#"):
            continue
        pending += line.rstrip("\\").rstrip() + " " if line.endswith("\\") else line
        if not line.endswith("\\"):
            commands.append(" ".join(pending.split()))
            pending = ""
    return commands


ALL = [(page, command) for page in PAGES for command in documented_commands(page)]


def _words(command: str) -> list[str]:
    return shlex.split(command, comments=True)


def _key(command: str) -> str:
    """``command`` without its comment, words re-quoted: what :data:`NOT_RUN` is keyed by."""
    return shlex.join(_words(command))


def _split_env(words: list[str]) -> tuple[list[str], list[str]]:
    """Leading ``NAME=value`` words (an environment for the command) and the command."""
    n = 0
    while n < len(words) and re.fullmatch(r"[A-Z_][A-Z0-9_]*=\S*", words[n]):
        n += 1
    return words[:n], words[n:]


def small(command: str, tmp: Path) -> list[str]:
    """``command`` as run here: ``/tmp/`` paths under ``tmp``, the small settings added to a
    Hydra stage or to a make target's ``ARGS``, make told not to reinstall the linked .venv."""
    env, words = _split_env([w.replace("/tmp/", f"{tmp}/") for w in _words(command)])
    if env:
        return ["env", *env, *small(shlex.join(words), tmp)]
    if words[0] == "make":
        target = next(w for w in words[1:] if "=" not in w and not w.startswith("-"))
        if target in HYDRA_TARGETS:
            args = [w for w in words if w.startswith("ARGS=")]
            extra = " ".join(TINY + (STRESS if target == "stress" else []))
            words = [w for w in words if not w.startswith("ARGS=")] + [
                f"ARGS={args[0][5:]} {extra}" if args else f"ARGS={extra}"]
        return [words[0], "-o", ".venv/.installed", "-o", ".venv/.sweep-installed", *words[1:]]
    module = words[2] if words[1:2] == ["-m"] else ""
    if module.startswith("stages.") and module.split(".")[1] in HYDRA_STAGES and "--help" not in words:
        # The small settings go before the page's own overrides, which win where they overlap.
        at = 3 + (words[3:4] == ["-m"])
        words = words[:at] + TINY + (STRESS if module == "stages.stress" else []) + words[at:]
    return words


def test_readme_is_short_with_the_two_commands_first():
    lines = (REPO / "README.md").read_text().splitlines()
    assert len(lines) <= 250, len(lines)
    head = "\n".join(lines[:40])
    assert "make reproduce" in head and "make test" in head


def test_the_docs_speak_of_the_project_only():
    for page in [*PAGES, REPO / "CHANGELOG.md"]:
        for n, line in enumerate(page.read_text().splitlines(), 1):
            assert not BANNED.search(line), f"{page.relative_to(REPO)}:{n}: {line}"


def test_the_docs_name_no_python_outside_the_venv():
    for page in PAGES:
        for n, line in enumerate(page.read_text().splitlines(), 1):
            assert not re.search(r"(?<![\w/.])python -m ", line), f"{page.relative_to(REPO)}:{n}: {line}"


def test_documented_commands_run_through_the_venv_or_make():
    assert len(ALL) >= 10
    # Each command left out of the full-size run is one the pages document.
    assert {_key(c) for c in NOT_RUN} <= {_key(c) for _, c in ALL}
    for page, command in ALL:
        first = _split_env(_words(command))[1][0]
        assert first in (".venv/bin/python", "make"), f"{page.relative_to(REPO)}: {command}"


def test_every_documented_command_is_well_formed(tmp_path: Path):
    """Each command's config composes (Hydra ``--cfg job``), its make target exists (``make -n``)
    and its options parse (``--help``), without running anything."""
    env = dict(os.environ, PYTHONHASHSEED="0")
    for page, command in ALL:
        # The environment a command sets (thread counts) changes nothing that is checked here.
        words = small(shlex.join(_split_env(_words(command))[1]), tmp_path)
        if words[0] == "make":
            check = words[:1] + ["-n"] + words[1:]
        elif words[2].split(".")[1] in HYDRA_STAGES:
            check = [w for w in words if w != "--help"] + (["--cfg", "job"] if "--cfg" not in words else [])
            if check[3:4] == ["-m"]:
                # --cfg composes one job: that of each swept key's first value.
                check = check[:3] + [re.sub(r"^([^=\[]+=[^,\[]*),.*$", r"\1", w) for w in check[4:]]
        else:
            check = words[:3] + ["--help"]
        proc = subprocess.run(check, cwd=REPO, capture_output=True, text=True, env=env, timeout=120)
        assert proc.returncode == 0, f"{page.relative_to(REPO)}: {command}\n{proc.stderr[-2000:]}"


def _scratch_repo(tmp: Path) -> Path:
    """A copy of the checkout's files (tracked and not ignored) with its .venv linked in."""
    listed = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=REPO, capture_output=True,
                            text=True, check=True).stdout.split("\n")
    root = tmp / "repo"
    for rel in filter(None, listed):
        source = REPO / rel
        if source.is_file():
            (root / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, root / rel)  # mtimes kept: make sees the same stamps
    (root / ".venv").symlink_to(REPO / ".venv")
    return root


@pytest.mark.slow
@pytest.mark.parametrize("page", [p for p in PAGES if documented_commands(p)], ids=lambda p: str(p.relative_to(REPO)))
def test_every_documented_command_runs(page: Path, tmp_path: Path):
    root = _scratch_repo(tmp_path)
    env = dict(os.environ, PYTHONHASHSEED="0")
    env.pop("MAKEFLAGS", None)
    for command in documented_commands(page):
        if _key(command) in {_key(c) for c in NOT_RUN}:
            continue
        proc = subprocess.run(small(command, tmp_path), cwd=root, capture_output=True, text=True, env=env,
                              timeout=900)
        assert proc.returncode == 0, f"{command}\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}"


@pytest.fixture(scope="module")
def two_experiments(tmp_path_factory) -> Path:
    """A tiny experiment (the stage tests' small settings) and a copy of it, side by side."""
    root = tmp_path_factory.mktemp("experiments")
    run_stage("reproduce", root / "one")
    shutil.copytree(root / "one", root / "two")
    return root


def test_the_readme_results_block_is_what_the_artifacts_give(two_experiments: Path, tmp_path: Path):
    experiments = [str(two_experiments / "one"), str(two_experiments / "two")]
    readme = tmp_path / "README.md"
    text = (REPO / "README.md").read_text()
    readme.write_text(text)

    def report(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "stages.report", *experiments, "--out",
                               str(tmp_path / "report.md"), *args], cwd=REPO, capture_output=True, text=True)

    proc = report("--check-readme", str(readme))
    assert proc.returncode == 1 and "results block differs from the artifacts" in proc.stderr
    assert report("--readme", str(readme)).returncode == 0
    written = readme.read_text()
    before, after = text.split("<!-- results:")[0], text.split("<!-- end of results -->")[1]
    assert written.startswith(before) and written.endswith(after)  # only the block changed
    block = written[len(before):len(written) - len(after)]
    # The numbers are those of the tables: the mean NRMSE at the first horizon.
    for name in ("one", "two"):
        with (two_experiments / name / "evaluate" / "nrmse.csv").open() as fh:
            mean = next(r for r in csv.DictReader(fh) if r["group"] == "mean" and r["horizon"] == "50")
        assert f"| `{name}` | {mean['n_flights']} | {float(mean['mean']):.4g} [" in block
    assert report("--check-readme", str(readme)).returncode == 0
    assert report("--readme", str(readme)).returncode == 0 and readme.read_text() == written  # deterministic


def test_a_stage_rerun_alone_marks_the_report_stale(two_experiments: Path, tmp_path: Path):
    copy = tmp_path / "one"
    shutil.copytree(two_experiments / "one", copy)
    run_stage("identify", copy, "identify=dmdc")
    out = tmp_path / "report.md"
    proc = subprocess.run([sys.executable, "-m", "stages.report", str(copy), "--out", str(out)], cwd=REPO,
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    text = out.read_text()
    assert "**`one` is stale**" in text and "identify/model.npz" in text
    from stages.report import readme_block

    assert "`one` (stale)" in readme_block([copy])
    assert "(stale)" not in readme_block([two_experiments / "two"])


def test_make_bench_writes_its_block_of_the_performance_page(tmp_path: Path):
    results = tmp_path / "simulate.json"
    results.write_text('{"meta": {"dt": 0.01}, "results": [{"K": 1, "rate": 7912.3}, {"K": 100, "rate": 5.5e5}],'
                       ' "horizons": {"20": {"median": 1.5, "p": {"x": null}}}}')
    page = tmp_path / "performance.md"
    text = (REPO / "docs" / "performance.md").read_text()
    page.write_text(text)
    proc = subprocess.run([sys.executable, "bench/report.py", str(results), "--out", str(page)], cwd=REPO,
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    written = page.read_text()
    begin, end = "<!-- bench results:", "<!-- end of bench results -->"
    assert written.split(begin)[0] == text.split(begin)[0] and written.split(end)[1] == text.split(end)[1]
    assert "| K | rate |\n|---|---|\n| 1 | 7912 |\n| 100 | 5.5e+05 |" in written
    assert "| horizons | median | p.x |\n|---|---|---|\n| 20 | 1.5 | - |" in written
    assert "- `meta.dt`: 0.01" in written


@pytest.mark.slow
def test_the_readme_block_is_what_full_size_experiments_give(tmp_path: Path):
    """The committed README's results block against the three experiments run at full size."""
    env = dict(os.environ, PYTHONHASHSEED="0")
    experiments = []
    for name in ("paper", "improved", "helix"):
        out = tmp_path / name
        proc = subprocess.run([sys.executable, "-m", "stages.reproduce", f"experiment={name}", f"artifacts_dir={out}"],
                              cwd=REPO, capture_output=True, text=True, env=env, timeout=1800)
        assert proc.returncode == 0, proc.stderr[-2000:]
        experiments.append(out)
    # The block names each experiment by its folder: the same names as under artifacts/.
    proc = subprocess.run([sys.executable, "-m", "stages.report", *map(str, experiments), "--out",
                           str(tmp_path / "report.md"), "--check-readme", str(REPO / "README.md")],
                          cwd=REPO, capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stderr
