"""``make results``: every ``docs/results/<study>.md`` is current, deterministic and rendered from JSON.

The pages are rendered by ``benchmarks/results.py`` (standard library only), loaded here by path.
Checks: the committed pages equal a fresh render, and planted defects are caught (a page edited by
hand, a missing page, an edited JSON value, a deleted ``command`` or header field); rendering twice
gives the same bytes; every number a page shows moves when the numbers of its JSON and CSV files
move (so none is typed into the renderer), and tiny fixtures give known rows; each page is headed
by commit, command and machine, links every file it cites, and carries no prose beyond its one
sentence and no date; every study of the redesign has a page and every committed JSON/CSV is on
one; the scripts record their command and commit.
"""
import glob
import json
import os
import re
import shutil
import subprocess

import pytest

from experiment_scripts import ROOT, load_experiment, load_module

results = load_module("pgjax_results", os.path.join(ROOT, "benchmarks", "results.py"))
DOCS = os.path.join(ROOT, "docs", "results")
PAGES = [page for page, *_ in results.STUDIES]

HW = {"cpu_model": "Fixture CPU", "cpu_count": 3, "affinity": [0, 1, 2], "loadavg": [0.25, 0.5, 0.75],
      "jax_devices": ["cpu:0"], "XLA_FLAGS": "", "versions": {"python": "3.11.7", "jax": "0.10.2"},
      "machine_speed": {"mjx_inverted_pendulum_steps_per_s": 102000.0, "speed_factor": 1.5, "batch": 512,
                        "steps": 100, "seconds": 9.0}}
COMMIT = "0123456789abcdef0123456789abcdef01234567"


def _write(root, rel, obj):
    path = os.path.join(root, rel)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        json.dump(obj, f)


def _rows(text, title_start):
    """The data rows of the first table after the line starting with ``title_start``."""
    lines = text.splitlines()
    i = next(k for k, line in enumerate(lines) if line.startswith(title_start))
    j = next(k for k in range(i, len(lines)) if lines[k].startswith("|---"))
    out = []
    for line in lines[j + 1:]:
        if not line.startswith("|"):
            break
        out.append([c.strip() for c in line.strip("|").split(" | ")])
    return out


# --- the committed pages -----------------------------------------------------------------------

def test_committed_pages_are_current():
    assert results.stale(DOCS) == [], "run `make results` and commit docs/results/*.md"
    for page in PAGES:
        assert os.path.exists(os.path.join(DOCS, page))


def test_rendering_twice_gives_identical_files(tmp_path):
    first = results.render(DOCS)
    assert results.render(DOCS) == first
    root = tmp_path / "results"
    shutil.copytree(DOCS, root, ignore=shutil.ignore_patterns("*.md", "*.png"))
    results.write(str(root))
    written = {p: (root / p).read_bytes() for p in PAGES}
    assert results.write(str(root)) == []
    assert {p: (root / p).read_bytes() for p in PAGES} == written


def test_a_failed_page_write_keeps_the_old_page_and_leaves_no_tmp(tmp_path, monkeypatch):
    root = tmp_path / "results"
    _write(str(root), "compile/x.json", {"results": {"mjx cold": {"process_s": 10.0, "compile_s": 5.0,
                                                                  "initial_eval_s": 1.0, "run_s": 2.0}}})
    results.write(str(root))
    before = (root / "compile-time.md").read_bytes()
    _write(str(root), "compile/x.json", {"results": {"mjx cold": {"process_s": 11.0, "compile_s": 5.0,
                                                                  "initial_eval_s": 1.0, "run_s": 2.0}}})

    def full_disk(src, dst):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(results.os, "replace", full_disk)
    with pytest.raises(OSError):
        results.write(str(root))
    assert (root / "compile-time.md").read_bytes() == before
    assert not glob.glob(str(root / "*.tmp"))


def test_a_stale_or_missing_page_is_caught(tmp_path):
    root = tmp_path / "results"
    _write(str(root), "compile/x.json", {"results": {"mjx cold": {"process_s": 10.0, "compile_s": 5.0,
                                                                  "initial_eval_s": 1.0, "run_s": 2.0}}})
    results.write(str(root))
    assert results.stale(str(root)) == []
    assert results.main(["--check", "--root", str(root)]) == 0
    page = root / "compile-time.md"
    page.write_text(page.read_text().replace("10.0", "9.0"))          # a number edited by hand
    assert results.stale(str(root)) == ["compile-time.md"]
    assert results.main(["--check", "--root", str(root)]) == 1
    results.write(str(root))
    (root / "tetris.md").unlink()
    assert results.stale(str(root)) == ["tetris.md"]
    results.write(str(root))
    _write(str(root), "compile/x.json", {"results": {"mjx cold": {"process_s": 11.0, "compile_s": 5.0,
                                                                  "initial_eval_s": 1.0, "run_s": 2.0}}})
    assert results.stale(str(root)) == ["compile-time.md"]          # a new run, the page not rerendered


# --- numbers come from the JSON -------------------------------------------------------------------

def test_an_empty_results_folder_gives_pages_without_numbers(tmp_path):
    pages = results.render(str(tmp_path))
    assert sorted(pages) == sorted(PAGES)
    for page, text in pages.items():
        assert "|---" not in text, page
        assert "No recorded run" in text, page
        for field in ("Commit", "Command", "Machine"):
            assert f"- **{field}:** no recorded run" in text, page


def test_locomotion_page_from_a_fixture(tmp_path):
    root = str(tmp_path)
    side = dict(seeds=3, finite_seeds=2, final_mean=1234.4, final_std=56.2, best_mean=1500.0, best_std=7.0,
                env_steps=3010561, wall_s=333.3, train_steps_per_s=22222.2, compile_s=12.34, steps_to_goal=123456,
                wall_to_goal=77.7, wall_to_brax_final=44.4, wall_ratio_to_brax=0.25, goal=900.0)
    rec = {"commit": COMMIT, "dirty": False, "command": "python benchmarks/locomotion.py --summary", "hardware": HW}
    _write(root, "locomotion/summary.json", {"envs": {"hopper": {"pgjax_ppo": side}}, **rec})
    _write(root, "locomotion/hopper-pgjax_ppo-seed0.json", {
        "env": "hopper", "side": "pgjax_ppo", "seed": 0, "train_steps_per_s": 35876.3, **rec,
        "load_before": [1.5, 1.25, 1.0],
        "curve": [{"env_steps": 0, "eval_return": 447.7}, {"env_steps": 1, "eval_return": 1999.6},
                  {"env_steps": 2, "eval_return": 952.0}]})
    text = results.render(root)["locomotion.md"]
    assert "- **Commit:** `0123456789ab`" in text
    assert "- **Command:** `python benchmarks/locomotion.py --summary`" in text
    assert ("- **Machine:** Fixture CPU, 3 CPUs (affinity [0, 1, 2]); devices cpu:0; python 3.11.7 jax 0.10.2; "
            "load average and machine speed per file (see Sources)") in text
    # the summary took no load of its own before its work, so no "at start"; a run's load_before is
    # its load at start, shown ahead of its machine record's (which a worker may take when it finishes)
    assert "devices cpu:0; load average [0.25, 0.5, 0.75]; machine speed 1.50 (bare MJX" in text
    assert "devices cpu:0; load average [1.5, 1.25, 1.0] at start; machine speed 1.50 (bare MJX" in text
    assert _rows(text, "### hopper (goal 900)") == [[
        "pgjax_ppo", "2/3", "1,234 ± 56", "1,500 ± 7", "3,010,561", "333", "22,222", "12.3", "123,456", "78",
        "44", "0.25"]]
    assert _rows(text, "### Runs") == [["hopper", "pgjax_ppo", "0", "952", "2,000", "35,876", "[1.5, 1.25, 1.0]"]]


def test_unrecorded_fields_say_so(tmp_path):
    root = str(tmp_path)
    _write(root, "seed_sweep/seed_sweep.json", {"hardware": HW, "rows": [dict(
        num_envs=16, seq_s=6.004, vmap_s=3.51, speedup=1.71, goal=2.0, goal_met=False, grouped_s=None,
        seq_train_steps_per_s=1000.0, vmap_train_steps_per_s=2000.0, compile_seq_s=10.0, compile_vmap_s=12.0,
        max_abs_param_diff=3e-7, bare_steps_per_s=71700.0, bare_steps_per_s_vmapped=69900.0)]})
    _write(root, "diagnostics/a/diagnostics.json", {"env": "tabular", "gamma": 0.9, "batches": 200, "ns": [2, 4],
                                                    "seed": 0, "cosine_target": 0.9, "versions": {"jax": "0.10.2"},
                                                    "rows": []})
    pages = results.render(root)
    text = pages["seed-sweep.md"]
    assert "- **Commit:** not recorded" in text and "- **Command:** not recorded" in text
    assert "- **Machine:** Fixture CPU" in text
    assert _rows(text, "## `seed_sweep/seed_sweep.json`") == [[
        "16", "6.00", "3.51", "1.71×", "≥ 2×: not met", "–", "1,000 → 2,000", "10.0 / 12.0", "3.0e-07",
        "71,700 → 69,900"]]
    assert "No recorded run: `benchmarks/sweep_hang_repro.py`" in text
    assert "- **Machine:** not recorded (versions: jax 0.10.2)" in pages["diagnostics.md"]


def _perturb(x):
    """Every number in a JSON value moved, those written inside strings too (``"batch_arg": "4"``,
    a grid ``"lr=3e-4,1e-3"``) and in keys that name a case (``"spring epochs 8"``); identifier keys
    (field names, env names) stay, so the renderer finds the same fields."""
    if isinstance(x, str):
        return re.sub(r"\d+", lambda m: str(int(m.group(0)) + 7), x)
    if isinstance(x, bool) or x is None:
        return x
    if isinstance(x, int):
        return x + 7
    if isinstance(x, float):
        return x * 1.37 + 1.11
    if isinstance(x, list):
        return [_perturb(v) for v in x]
    return {(k if k.isidentifier() else _perturb(k)): _perturb(v) for k, v in x.items()}


# A number on a page: digits not inside a word, a version (``3.11.7``) or a device name (``cpu:0``).
NUMBER = re.compile(r"(?<![\w.:])[-−]?\d[\d,]*(?:\.\d+)?(?:e[-+]?\d+)?(?![\w.])")


def _numbers(line):
    """The numbers of a page line outside code spans, link targets and images (file names,
    commands and figure captions)."""
    if line.startswith("!["):
        return []
    line = re.sub(r"\]\([^)]*\)", "]", re.sub(r"`[^`]*`", "", line))
    return NUMBER.findall(line)


def _bump(m):
    """A number of a CSV cell moved as ``_perturb`` moves a JSON number."""
    text = m.group(0)
    return str(int(text) + 7) if re.fullmatch(r"-?\d+", text) else repr(float(text) * 1.37 + 1.11)


def _copy(tmp_path, pages=True):
    """A copy of the committed results folder (its pages too where ``pages``), beside the figures
    the pages link (``../figures``), so a render of it is the render of the committed one."""
    root = tmp_path / "docs" / "results"
    shutil.copytree(DOCS, root, ignore=None if pages else shutil.ignore_patterns("*.md"))
    (tmp_path / "docs" / "figures").symlink_to(os.path.join(os.path.dirname(DOCS), "figures"))
    return root


def _perturbed_copy(tmp_path):
    """The committed results folder with every number of its JSON and CSV files moved."""
    root = _copy(tmp_path, pages=False)
    for dirpath, _, files in os.walk(root):
        for name in files:
            path = os.path.join(dirpath, name)
            if name.endswith(".json"):
                with open(path) as f:
                    obj = json.load(f)
                with open(path, "w") as f:
                    json.dump(_perturb(obj), f)
            elif name.endswith(".csv"):
                with open(path) as f:
                    lines = f.read().splitlines()
                with open(path, "w") as f:
                    f.write("\n".join([lines[0]] + [re.sub(r"-?\d+(\.\d+)?(e[-+]?\d+)?", _bump, line)
                                                     for line in lines[1:]]))
    return root


# Numbers a page shows that are counts of files, not values in them.
COUNTS = re.compile(r"^- \*\*Machine:\*\* \d+ files: |^- \*\*\w+:\*\* varies by file")


def test_every_number_on_a_page_comes_from_its_json(tmp_path):
    """Move every number in the JSON (and CSV) files: each number a committed page shows moves
    with them, at the same place on the same line, so none is typed into the renderer. The fixed
    parts are the title, the one sentence per study and the table headers."""
    before, after = results.render(DOCS), results.render(str(_perturbed_copy(tmp_path)))
    fixed = {title for _, title, _, _ in results.STUDIES} | {what for _, _, what, _ in results.STUDIES}
    checked = 0
    for page in PAGES:
        old, new = before[page].splitlines(), after[page].splitlines()
        assert len(old) == len(new), page
        for k, (a, b) in enumerate(zip(old, new)):
            is_table_header = k + 1 < len(old) and old[k + 1].startswith("|---")
            if is_table_header or a.lstrip("# ") in fixed or a == results.GENERATED:
                continue
            xs, ys = _numbers(a), _numbers(b)
            if COUNTS.match(a):              # "31 files: …": the counts stay, the hardware moves
                assert a != b or "varies by file" in a, (page, a)   # commits and commands hold no number
                continue
            assert len(xs) == len(ys), (page, a, b)
            for x, y in zip(xs, ys):
                assert x != y, (page, a, x)
                checked += 1
    assert checked > 1000


def test_an_edited_json_value_or_a_deleted_record_field_is_caught(tmp_path):
    """Planted defects in a copy of the committed results: a changed number and a deleted
    ``command`` field each leave exactly their page stale, and the rerender shows the defect."""
    root = _copy(tmp_path)
    assert results.stale(str(root)) == []
    summary = root / "locomotion" / "summary.json"
    obj = json.loads(summary.read_text())
    side = obj["envs"]["hopper"]["pgjax_ppo"]
    side["final_mean"] += 100.0
    summary.write_text(json.dumps(obj))
    assert results.stale(str(root)) == ["locomotion.md"]
    results.write(str(root))
    earlier = (root / "locomotion.md").read_text().split("## Earlier protocol", 1)[1]   # the fair section has its own
    row = next(r for r in _rows(earlier, "### hopper") if r[0] == "pgjax_ppo")
    assert row[2] == results.pm(side["final_mean"], side["final_std"])

    cpi = root / "cpi" / "cpi.json"
    obj = json.loads(cpi.read_text())
    del obj["command"]
    cpi.write_text(json.dumps(obj))
    assert results.stale(str(root)) == ["cpi.md"]
    results.write(str(root))
    assert _header((root / "cpi.md").read_text())["Command"] == "not recorded"


# --- every page: header, links, coverage, no journal ---------------------------------------------

HEADER = re.compile(r"^- \*\*(Commit|Command|Machine):\*\* (.+)$")


def _header(text):
    """``{field: value}`` of the page's header bullets (the block after the study sentence)."""
    fields = {}
    for line in text.splitlines():
        m = HEADER.match(line)
        if m:
            assert m.group(1) not in fields, f"{m.group(1)} twice"
            fields[m.group(1)] = m.group(2)
    return fields


def _header_ok(text):
    lines = text.splitlines()
    return (lines[0].startswith("# ") and lines[2] == results.GENERATED
            and [HEADER.match(line) and HEADER.match(line).group(1) for line in lines[6:9]]
            == ["Commit", "Command", "Machine"] and all(v.strip() for v in _header(text).values()))


def test_each_page_is_headed_by_commit_command_and_machine():
    for page in PAGES:
        text = open(os.path.join(DOCS, page), encoding="utf-8").read()
        assert _header_ok(text), page
        planted = "\n".join(line for line in text.splitlines() if not line.startswith("- **Command:**"))
        assert not _header_ok(planted), page                        # a deleted header field is caught
        assert not _header_ok(text.replace(text.splitlines()[8], "- **Machine:** "))   # so is an empty one


def test_each_page_links_the_files_it_cites():
    for page, _, _, fn in results.STUDIES:
        text = open(os.path.join(DOCS, page), encoding="utf-8").read()
        sources, _ = fn(DOCS)
        for name, _ in sources:
            assert f"[`{name}`]({name})" in text, (page, name)
        for target in re.findall(r"\]\(([^)]+)\)", text):
            assert os.path.exists(os.path.normpath(os.path.join(DOCS, target))), (page, target)


def test_every_recorded_file_is_shown_on_a_page():
    """No JSON or CSV under docs/results is committed without a page that links it."""
    linked = set()
    for page in PAGES:
        text = open(os.path.join(DOCS, page), encoding="utf-8").read()
        linked.update(os.path.normpath(t) for t in re.findall(r"\]\(([^)]+)\)", text))
    data = {os.path.relpath(os.path.join(d, n), DOCS) for d, _, names in os.walk(DOCS) for n in names
            if n.endswith((".json", ".csv")) and not (n.endswith(".csv") and os.path.exists(
                os.path.join(d, n[:-4] + ".json")))}                  # a CSV beside its JSON twin
    assert sorted(data - linked) == []


def test_every_study_of_the_redesign_has_a_page():
    studies = {"locomotion": "locomotion.md", "vs Brax PPO": "vs-brax-ppo.md", "sweeps": "sweeps.md",
               "seed sweep": "seed-sweep.md", "XLA:CPU hang": "seed-sweep.md", "Tetris": "tetris.md",
               "CPI": "cpi.md", "compile time": "compile-time.md", "diagnostics": "diagnostics.md"}
    assert set(studies.values()) <= set(PAGES)
    assert "XLA:CPU hang" in open(os.path.join(DOCS, "seed-sweep.md"), encoding="utf-8").read()
    assert sorted(glob.glob(os.path.join(DOCS, "*.md"))) == sorted(os.path.join(DOCS, p) for p in PAGES)


DATE = re.compile(r"\b(19|20)\d\d-\d\d-\d\d\b|\b\d\d?:\d\d(:\d\d)? ?(UTC|GMT)\b|\b(Jan|Feb|Mar|Apr|May|Jun|Jul|Aug|"
                  r"Sep|Oct|Nov|Dec)[a-z]* \d{1,2}\b|\b(today|yesterday|tonight|I stopped|where I)\b", re.I)


def test_pages_carry_no_journal_prose_or_dates():
    """A page is its header, headings, tables, figures and links, and its one sentence: no other
    prose line, and no date anywhere."""
    fixed = {what for _, _, what, _ in results.STUDIES} | {results.GENERATED}
    for page in PAGES:
        text = open(os.path.join(DOCS, page), encoding="utf-8").read()
        assert not DATE.search(text), (page, DATE.search(text).group(0))
        for line in text.splitlines():
            assert (not line or line in fixed or line.startswith(("#", "|", "- **", "![", "[`", "No recorded run",
                                                                   "Jumanji: "))), (page, line)


# --- the scripts record their command and commit --------------------------------------------------

def test_provenance_names_the_command_and_commit():
    rec = results.provenance(os.path.join(ROOT, "benchmarks", "seed_sweep.py"), ["--repeats", "3", "--out", "a b"])
    assert rec["command"] == "python benchmarks/seed_sweep.py --repeats 3 --out 'a b'"
    head = subprocess.run(["git", "-C", ROOT, "rev-parse", "HEAD"], capture_output=True, text=True)
    if head.returncode == 0:
        assert rec["commit"] == head.stdout.strip() and isinstance(rec["dirty"], bool)
    else:  # not a git checkout: nothing is invented
        assert rec["commit"] is None


def test_a_changed_result_file_is_not_a_dirty_tree_but_a_changed_source_file_is(tmp_path):
    """A benchmark phase rewrites its tracked summary.json; the next phase's runs must not be
    labelled "with uncommitted changes" for it. A change to code still is."""
    from pgjax.runner import machine
    git = lambda *a: subprocess.run(["git", "-C", str(tmp_path), *a], check=True, capture_output=True)
    git("init", "-q")
    (tmp_path / "docs" / "results").mkdir(parents=True)
    (tmp_path / "docs" / "results" / "summary.json").write_text("{}")
    (tmp_path / "run.py").write_text("x = 1")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "c")
    sub = tmp_path / "docs"                                   # asked from below the top, as runs are
    assert machine.git_state(str(sub))["dirty"] is False
    (tmp_path / "docs" / "results" / "summary.json").write_text('{"a": 1}')
    assert machine.git_state(str(sub))["dirty"] is False
    (tmp_path / "run.py").write_text("x = 2")
    assert machine.git_state(str(sub))["dirty"] is True


def test_each_json_writer_records_its_provenance():
    writers = ["benchmarks/seed_sweep.py", "benchmarks/tetris.py", "benchmarks/compile_time.py",
               "benchmarks/vs_brax_ppo.py", "benchmarks/backends.py", "benchmarks/fisher.py", "benchmarks/suites.py",
               "experiments/cpi.py", "experiments/cpi_tetris.py"]
    for rel in writers:
        src = open(os.path.join(ROOT, rel)).read()
        dumps = src.count("json.dump(") + src.count("write_json_atomic(")
        assert dumps and src.count("provenance(") >= dumps, rel


@pytest.mark.long  # runs experiments/cpi.py --fast (≈ 15-30 s on 2 cores); the check above is static
def test_cpi_json_renders_its_page(tmp_path):
    out = tmp_path / "cpi"
    load_experiment("cpi").main(["--fast", "--out", str(out)])
    rec = json.loads((out / "cpi.json").read_text())
    assert rec["command"] == f"python experiments/cpi.py --fast --out {out}"
    text = results.render(str(tmp_path))["cpi.md"]
    assert f"- **Command:** `{rec['command']}`" in text
    first = rec["rows"][0]
    assert _rows(text, "### `cpi/cpi.json`")[0] == (
        [f"{first['alpha']:.2f}"] + [f"{x:.4f}" for x in first["J_over_J_star"]]
        + [f"{first['frac_dJ_negative']:.2f}", f"{first['std_J_second_half']:.4f}",
           f"{first['frac_dJ_above_bound']:.2f}"])


def test_fair_locomotion_section_from_a_fixture(tmp_path):
    """The fair protocol's summary renders its held-out table, verdicts, goals and controls; with no
    summary the page says how to record one."""
    root = str(tmp_path)
    assert "No recorded run. To record one: `python benchmarks/locomotion.py --phase all`" in results.render(
        root)["locomotion.md"]
    rec = {"commit": COMMIT, "dirty": False, "command": "python benchmarks/locomotion.py --phase summary",
           "hardware": HW}
    stats = {"seeds": 5, "final": {"iqm": [101.5, 100.2, 103.9], "mean": 101.7, "sd": 1.58},
             "last10": {"iqm": [95.5, 94.0, 97.0], "mean": 95.2, "sd": 3.4}, "wall_s": 4.25, "wall_without_eval_s": 2.5,
             "compile_total_s": 3.25, "train_steps_per_s": 1234.0}
    _write(root, "locomotion/fair/summary.json", {**rec, "fast": False, "protocol": {
        "configs_per_side": 6, "tuning_seeds": [100], "tune_steps": 983040, "heldout_seeds": [1000, 1001],
        "heldout_steps": 2949120, "eval_interval": 245760, "eval": "deterministic"},
        "envs": {"hopper": {"eval_steps_equal": True, "sides": {"pgjax_ppo": stats},
                            "pairs": {"pgjax_ppo vs brax_ppo": {"verdict": "tie", "welch_p": 0.4125,
                                                               "mann_whitney_p": 0.5}}}},
        "goals": {"per_env": {"hopper": {"best_baseline": "brax_ppo", "baseline_final_iqm": [99.5, 98.0, 101.0],
                                         "pgjax_final_iqm": [101.5, 100.2, 103.9], "wall_ratio_to_best_final": 0.75}},
                  "iqm_ge_best_every_env": True, "ahead_on": [], "ahead_on_two": False, "wall_ratio_at_most": 0.5,
                  "wall_ratio_met": False, "matched_throughput_at_least": 1.5,
                  "matched_throughput_ratio": {"hopper": 1.25}, "matched_throughput_met": False},
        "controls": {"hopper": {"physics": {"brax": {"jax": "0.9.2", "steps_per_s": [80.0, 90.0], "rounds": 2,
                                                     "median_steps_per_s": 85.0, "ratio_to_pgjax_venv": 0.85}},
                                "throughput": {"brax_ppo (matched)": {"train_steps_per_s": 1500.0,
                                                                      "compile_total_s": 2.5,
                                                                      "load_before": [0.5, 0.25, 0.125]}}}}})
    text = results.render(root)["locomotion.md"]
    assert _rows(text, "### hopper") == [["pgjax_ppo", "5", "101.5 [100.2, 103.9]", "102 ± 2", "95.5 [94.0, 97.0]",
                                          "95 ± 3", "4", "2", "3.2", "1,234"]]
    assert _rows(text, "| pair | verdict") == [["pgjax_ppo vs brax_ppo", "tie", "0.412", "0.5"]]
    goals = _rows(text, "### Goals")
    assert [g[2] for g in goals] == ["yes", "no", "no", "no"] and goals[2][1] == "hopper: 0.75"
    assert _rows(text, "### Controls: the bare physics") == [["hopper", "brax", "0.9.2", "2", "85", "0.85"]]
    with open(os.path.join(root, "locomotion", "fair", "summary.json")) as f:
        fair = json.load(f)
    fair["goals"]["per_env"]["hopper"]["wall_ratio_to_best_final"] = None   # pgjax never reaches it
    _write(root, "locomotion/fair/summary.json", fair)
    assert _rows(results.render(root)["locomotion.md"], "### Goals")[2][1] == "hopper: never reached"
    assert _rows(text, "### Controls: throughput") == [["hopper", "brax_ppo (matched)", "1,500", "2.5",
                                                        "[0.5, 0.25, 0.125]"]]
