"""The docs as a front door: README.md short and current, BUILD_NOTES.md a document rather than a
journal, the README's example runnable, its generated blocks current, and no docstring pointing
into BUILD_NOTES. Each check is a function over text, so ``test_the_doc_checks_can_fail`` plants
every defect once."""
import contextlib
import importlib
import io
import json
import pathlib
import re
import shlex
import types

import pytest

import pgjax
from pgjax.cli import parser
from pgjax.registry import tables

ROOT = pathlib.Path(__file__).resolve().parents[1]
README_MAX_LINES = 250
BUILD_NOTES_MAX_CHARS = 50_000
EXAMPLE_MAX_LINES = 10

_MONTH = r"(?:Jan|Feb|Mar|Apr|May|Jun|Jul|Aug|Sep|Oct|Nov|Dec)[a-z]*\.?"
JOURNAL = re.compile("|".join([
    r"where I stopped", r"\bthis session\b", r"\bsessions? \d", r"\b(?:earlier|previous|later) sessions\b",
    r"\b20\d\d-\d\d-\d\d\b", rf"\b\d{{1,2}} {_MONTH} 20\d\d\b", rf"\b{_MONTH} \d{{1,2}},? 20\d\d\b",
    r"\bload average\b", r"\bload\s*(?:≈|~|=|of)?\s*\d", r"\bidle (?:\d-core )?machine\b",
    r"\bspeed factor\b", r"\bmachine speed\b",
]), re.IGNORECASE)
"""Marks of a lab log, in README.md and BUILD_NOTES.md alike: stopping notes and session numbers,
dates, and the machine's load or calibrated speed at the time of a measurement."""

SPEED_FACTORS = re.compile(r"\d(?:\.\d+)?\s?×(?!\s?\d)|\b\d+(?:\.\d+)?x (?:faster|slower)\b|\b(?:faster|slower) than\b",
                           re.IGNORECASE)
"""README.md only: speed ratios such as "3.67× faster" (a size such as 10×20 is not one). They hold
for one machine and one load, so they live on the docs/results pages beside the machine record."""


def too_big(text: str, max_lines: int = None, max_chars: int = None) -> str:
    """Why ``text`` is over its size limit ("" when it is not)."""
    if max_lines is not None and len(text.splitlines()) > max_lines:
        return f"{len(text.splitlines())} lines (at most {max_lines})"
    if max_chars is not None and len(text) > max_chars:
        return f"{len(text):,} characters (at most {max_chars:,})"
    return ""


def journal_lines(text: str, pattern: re.Pattern = JOURNAL) -> list:
    """``line number: line`` of every line of ``text`` that ``pattern`` (default: a journal mark) matches."""
    return [f"{i}: {line.strip()}" for i, line in enumerate(text.splitlines(), 1) if pattern.search(line)]


def section(text: str, heading: str) -> str:
    """The body of the Markdown section ``## heading`` of ``text`` (``ValueError`` if there is none)."""
    m = re.search(rf"^## {re.escape(heading)}\n(.*?)(?=^## |\Z)", text, re.S | re.M)
    if not m:
        raise ValueError(f"no section '## {heading}'")
    return m.group(1)


def table_rows(text: str) -> list:
    """The cells of each body row of the Markdown tables in ``text`` (header and rule rows left out)."""
    rows, in_body = [], False
    for line in text.splitlines():
        if not line.startswith("|"):
            in_body = False
        elif re.fullmatch(r"\|[\s:|-]*-[\s:|-]*\|", line):
            in_body = True
        elif in_body:
            rows.append([c.strip() for c in line.strip().strip("|").split(" | ")])
    return rows


_NUMBER = re.compile(r"(?<![\w.,])(\d{1,3}(?:,\d{3})+|\d+)(\.\d+)?([kM]?)(?![\w,]*\d)")


def numbers(text: str) -> list:
    """The numbers written in ``text`` outside code spans, as ``(written, value, decimals, scale)``:
    "1,140" is 1140 with 0 decimals, "0.55" has 2, "3M" is 3 at a scale of a million."""
    out = []
    for m in _NUMBER.finditer(re.sub(r"`[^`]*`", "", text)):
        whole, frac, suffix = m.groups()
        value = float(whole.replace(",", "") + (frac or ""))
        out.append((m.group(0), value, len(frac) - 1 if frac else 0, {"": 1, "k": 1e3, "M": 1e6}[suffix]))
    return out


def json_numbers(data) -> list:
    """Every number (not bool) anywhere in the parsed JSON ``data``."""
    if isinstance(data, dict):
        return [x for v in data.values() for x in json_numbers(v)]
    if isinstance(data, list):
        return [x for v in data for x in json_numbers(v)]
    return [data] if isinstance(data, (int, float)) and not isinstance(data, bool) else []


def unsupported_numbers(headline: str, values) -> list:
    """The numbers of ``headline`` that no value of ``values`` gives when rounded as written."""
    return [written for written, x, decimals, scale in numbers(headline)
            if not any(round(v / scale, decimals) == x for v in values)]


def cli_errors(block: str) -> list:
    """``line: error`` for each ``pgjax ...`` command of the shell ``block`` that the pgjax parser
    refuses (``--help`` lines are skipped: they exit by design). Only the flags are checked; values
    are validated later, by the registry, when a command runs."""
    out = []
    for line in block.replace("\\\n", " ").splitlines():
        args = shlex.split(line, comments=True)
        if not args or args[0] != "pgjax" or "--help" in args:
            continue
        err = io.StringIO()
        try:
            with contextlib.redirect_stderr(err):
                parser().parse_args(args[1:])
        except SystemExit as e:
            out.append(f"{line.split('#')[0].strip()}: exit {e.code}: {err.getvalue().strip()}")
    return out


def make_targets(makefile: str) -> set:
    """The targets a Makefile's text defines."""
    return set(re.findall(r"^([A-Za-z][\w.-]*)\s*:(?!=)", makefile, re.M))


def first_block(text: str, lang: str = "python") -> str:
    """The code of the first ```lang fenced block of ``text`` (``ValueError`` if there is none)."""
    m = re.search(rf"^```{lang}\n(.*?)^```", text, re.S | re.M)
    if not m:
        raise ValueError(f"no ```{lang} block")
    return m.group(1)


def code_lines(code: str) -> int:
    """Lines of ``code`` that are neither blank nor only a comment."""
    return sum(1 for line in code.splitlines() if line.strip() and not line.strip().startswith("#"))


def run_example(code: str) -> str:
    """Execute ``code`` in a fresh namespace; what it printed."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code, "README.md example", "exec"), {"__name__": "__readme__"})
    return out.getvalue()


def build_notes_citations(sources) -> list:
    """``path:line`` of every line of ``sources`` (``{path: text}``) that mentions BUILD_NOTES."""
    return [f"{path}:{i}" for path, text in sources.items()
            for i, line in enumerate(text.splitlines(), 1) if "BUILD_NOTES" in line]


def broken_links(text: str, base: pathlib.Path) -> list:
    """The relative Markdown link targets of ``text`` that name no file or folder under ``base``."""
    targets = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text)
    return [t for t in targets if "://" not in t and not (base / t).exists()]


def missing_tests(text: str, tests: pathlib.Path) -> list:
    """The tests the fault table of ``text`` names (`file.py::name`, or `::name` after a cell's
    `file.py::…`; a trailing "…" is a prefix) that no ``def`` under ``tests`` defines."""
    out = []
    for row in table_rows(section(text, "9. Faults and their tests")):
        current = None
        for ref in re.findall(r"`([\w./]*\.py)?(?:::([\w…]+))?`", row[-1]):
            current = ref[0] or current
            if not ref[1] or current is None:
                continue
            path, name = tests / current, ref[1]
            code = path.read_text() if path.is_file() else ""
            pattern = rf"^def {re.escape(name.rstrip('…'))}" + ("" if name.endswith("…") else r"\(")
            if not re.search(pattern, code, re.M):
                out.append(f"{current}::{name}")
    return out


def _read(name: str) -> str:
    return (ROOT / name).read_text()


def test_readme_is_short():
    problem = too_big(_read("README.md"), max_lines=README_MAX_LINES)
    assert not problem, f"README.md has {problem}: move detail to docs/"


def test_build_notes_is_short():
    problem = too_big(_read("BUILD_NOTES.md"), max_chars=BUILD_NOTES_MAX_CHARS)
    assert not problem, f"BUILD_NOTES.md has {problem}"


@pytest.mark.parametrize("name", ["README.md", "BUILD_NOTES.md"])
def test_no_journal_entries(name):
    found = journal_lines(_read(name))
    assert not found, f"{name} reads as a journal ({len(found)} lines), e.g.:\n" + "\n".join(found[:10])


def test_readme_has_no_speed_factors():
    found = journal_lines(_read("README.md"), SPEED_FACTORS)
    assert not found, "speed ratios belong on a docs/results page beside its machine record:\n" + "\n".join(found)


def test_the_readme_example_runs():
    """The first ```python block of README.md: at most ten lines of code, and it runs as printed."""
    code = first_block(_read("README.md"))
    assert code_lines(code) <= EXAMPLE_MAX_LINES, f"the README example has {code_lines(code)} lines of code"
    assert run_example(code).strip()


def test_the_readme_commands_parse():
    """Every ``pgjax`` line of the README's command-line block is accepted by ``pgjax.cli.parser``."""
    block = first_block(section(_read("README.md"), "Command line"), "sh")
    assert len([line for line in block.splitlines() if line.startswith("pgjax ")]) >= 5
    assert cli_errors(block) == []


def test_the_results_numbers_come_from_their_files():
    """Each number in the README's results table is a value of a JSON file named in its row's last
    column, rounded as written; a row with numbers must name at least one such file."""
    rows = table_rows(section(_read("README.md"), "Results"))
    assert rows, "README.md has no results table"
    for study, headline, data in rows:
        files = [ROOT / f for f in re.findall(r"`([^`]+\.json)`", data)]
        if not numbers(headline):
            continue
        assert files and all(f.is_file() for f in files), f"{study}: its numbers need an existing JSON file ({data})"
        values = [v for f in files for v in json_numbers(json.loads(f.read_text()))]
        assert unsupported_numbers(headline, values) == [], f"{study}: numbers not in {data}"


def test_the_readme_make_targets_exist():
    named = set(re.findall(r"`?make ([a-z][\w-]*)", _read("README.md")))
    assert named >= {"demo", "test"}, "README.md must give the two set-up commands, make demo and make test"
    assert sorted(named - make_targets(_read("Makefile"))) == []


def test_generated_blocks_are_current():
    """Regenerate with ``python -m pgjax.registry.tables`` (from the repository root)."""
    placed = [b for names in tables.FILES.values() for b in names]
    assert sorted(placed) == sorted(tables.blocks()), "each generated block belongs in exactly one file"
    assert tables.stale(str(ROOT)) == []


def test_public_names_are_the_packages_all():
    """The README's public-names block, read from source, equals each package's ``__all__`` at run
    time, and every name in it resolves."""
    listed = tables.public_names()
    assert list(listed) == ["pgjax"] + [f"pgjax.{layer}" for layer in pgjax.LAYERS]
    for package, (modules, names) in listed.items():
        mod = importlib.import_module(package)
        assert sorted(modules + names) == sorted(mod.__all__), package
        missing = [n for n in mod.__all__ if not hasattr(mod, n)]
        assert not missing, f"{package}.__all__ names what it does not define: {missing}"
        assert all(isinstance(getattr(mod, n), types.ModuleType) for n in modules), package
        assert not any(isinstance(getattr(mod, n), types.ModuleType) for n in names), package


def test_no_docstring_cites_build_notes():
    sources = {str(p.relative_to(ROOT)): p.read_text() for p in sorted((ROOT / "pgjax").rglob("*.py"))}
    found = build_notes_citations(sources)
    assert not found, "state the contract and the reason instead of pointing into BUILD_NOTES: " + ", ".join(found)


def test_the_fault_table_names_tests_that_exist():
    assert missing_tests(_read("BUILD_NOTES.md"), ROOT / "tests") == []


def test_readme_links_resolve():
    assert broken_links(_read("README.md"), ROOT) == []


def test_the_doc_checks_can_fail(tmp_path):
    """Every defect the checks above look for, planted once."""
    assert too_big("x\n" * (README_MAX_LINES + 1), max_lines=README_MAX_LINES).startswith("251 lines")
    assert too_big("x" * (BUILD_NOTES_MAX_CHARS + 1), max_chars=BUILD_NOTES_MAX_CHARS).startswith("50,001")
    assert too_big("x\n" * README_MAX_LINES, max_lines=README_MAX_LINES) == ""
    for line in ["Where I stopped: the sweep", "in this session", "session 13 reran it", "in earlier sessions",
                 "measured 2026-12-20", "on 16 December 2026", "on Dec 16, 2026", "load average 3.4",
                 "load ≈ 2.5–4.9", "on an idle machine", "idle 2-core machine", "speed factor 1.8",
                 "machine speed 1.64"]:
        assert journal_lines(f"fine\n{line}\n") == [f"2: {line}"], line
    assert journal_lines("the session's key is fixed; the workload; 2026 runs; an idle loop; 16 seeds") == []
    for line in ["trains 3.67× faster", "1.12× train (4)", "2x faster", "slower than the loop"]:
        assert journal_lines(line, SPEED_FACTORS) == [f"1: {line}"], line
    assert journal_lines("10×20 Tetris, 3 seeds × 3M steps, num_epochs × num_minibatches", SPEED_FACTORS) == []
    with pytest.raises(ValueError):
        first_block("```sh\nls\n```\n")
    assert code_lines(first_block("```python\n# c\nimport os\n\nx = 1\n```\n")) == 2
    with pytest.raises(ZeroDivisionError):
        run_example("1 / 0\n")
    assert cli_errors("pgjax train --env x --bogus 1  # a flag nobody declares\n"
                      "pgjax sweep --grid lr=1 \\\n    --no-such-flag\n"
                      "pgjax train --help\n")[0].startswith("pgjax train --env x --bogus 1: exit 2")
    assert len(cli_errors("pgjax sweep --grid lr=1 \\\n    --no-such-flag\n")) == 1
    assert make_targets("demo: $(STAMP)\n\t$(PY) x\nPY := y\n") == {"demo"}
    text = (ROOT / "README.md").read_text()
    assert section("# t\n## A\na\n## B\nb\n", "A") == "a\n"
    rows = table_rows("| h | i |\n|---|---|\n| a | b |\n\n| c |\n")
    assert rows == [["a", "b"]]
    assert [n[0] for n in numbers("hopper 1,140 vs 431, `ppo` 3 seeds × 3M, γ = 0.9, walker2d")] == \
        ["1,140", "431", "3", "3M", "0.9"]
    assert unsupported_numbers("1,140 vs 431, 3M steps, bias 0.55", [1140.3, 430.6, 3010560, 0.5517]) == []
    assert unsupported_numbers("1,141 vs 431, 4M steps, bias 0.56", [1140.3, 430.6, 3010560, 0.5517]) == \
        ["1,141", "4M", "0.56"]
    assert json_numbers({"a": [1, {"b": 2.5}], "c": True, "d": "3"}) == [1, 2.5]
    stale = re.sub(r"(<!-- methods-table:begin -->\n).*?(<!-- methods-table:end -->)",
                   lambda m: m.group(1) + "| an old row |\n" + m.group(2), text, flags=re.S)
    assert stale != text and tables.render(stale) != stale
    with pytest.raises(ValueError, match="public-api"):
        tables.render(text.replace("<!-- public-api:begin -->", ""))
    assert build_notes_citations({"pgjax/x.py": '"""Why (BUILD_NOTES "Sweeps")."""\n'}) == ["pgjax/x.py:1"]
    (tmp_path / "test_a.py").write_text("def test_one():\n    pass\ndef test_two_long_name(x):\n    pass\n")
    faults = ("## 9. Faults and their tests\n| fault | test |\n|---|---|\n"
              "| x | `test_a.py::test_one`, `::test_gone`, `test_b.py::test_one` |\n"
              "| y | `test_a.py::test_two_…`, `test_a.py::test_on`, `test_a.py` (long) |\n## 10. Next\n")
    assert missing_tests(faults, tmp_path) == ["test_a.py::test_gone", "test_b.py::test_one", "test_a.py::test_on"]
    (tmp_path / "there.md").write_text("")
    assert broken_links("[a](there.md) [b](gone.md#x) [c](https://example.org)", tmp_path) == ["gone.md"]
