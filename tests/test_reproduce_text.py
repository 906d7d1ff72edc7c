"""No number in a ``pgjax reproduce`` row's text that the row did not compute in that run.

A row's reference, measured value and note are f-strings: their formatted fields are the run's
numbers, their literal parts are fixed prose. So the numbers a row did not produce are exactly the
digits in the literal parts of its strings, and this test reads them from the source (the
rendered report cannot tell a formatted 10 from a typed one). Allowed in literal text: section,
equation, algorithm and year citations; digits inside mathematical notation (x_(T−2), 1/T, 2Qx);
dtype names; and the numbers a module declares in ``QUOTED`` (values quoted from the lecture or a
paper, each with its source). Settings such as T or M are formatted from the variables the row ran
with, so the text cannot drift from the code.
"""
import ast
import pathlib
import re

import pytest

ROWS = sorted((pathlib.Path(__file__).resolve().parents[1] / "pgjax" / "studies" / "reproduce").glob("*_rows.py"))

NUMBER = re.compile(r"\d[\d,.]*\d|\d")
CITATION = re.compile(r"§\s?\d+(\.\d+)*(–\d+(\.\d+)*)?|Eqs?\.\s?\d+(\.\d+)*((–|, | and )\d+(\.\d+)*)*"
                      r"|Alg\.\s?\d+(–\d+)?|Thm\.?\s?\d+(\.\d+)?|\b(19|20)\d\d\b")
MATH = re.compile(r"[A-Za-zα-ωΑ-Ω_)]\s?[−+-]\s?\d+\b|\b\d+\s?[−+-]\s?[A-Za-zγλα-ω(]|\b\d+/[A-Za-z(]|[_^]\(?\d"
                  r"|[A-Za-zα-ωΑ-Ω]\d\b|\b\d[A-Z][a-zᵀ]?|\d‖|[A-Za-z]=\d+|\d/\||float(16|32|64)|N\(0, 1\)")
PLACEHOLDER = re.compile(r"\{[^{}]*\}")   # a str.format field: filled from the run


def literal_texts(tree: ast.Module):
    """``(line, text)`` of every string constant that is prose: not a docstring, not a format spec,
    not a bare number (a command-line argument such as ``"--height", "10"``)."""
    skip = set()
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(node, (ast.Module, ast.FunctionDef, ast.ClassDef)) and body and isinstance(body[0], ast.Expr) \
                and isinstance(body[0].value, ast.Constant):
            skip.add(id(body[0].value))
        if isinstance(node, ast.Module):      # attribute docstrings: a bare string after an assignment
            skip.update(id(n.value) for n in node.body if isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant))
        if isinstance(node, ast.FormattedValue) and node.format_spec is not None:
            skip.update(id(n) for n in ast.walk(node.format_spec))
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in skip \
                and not re.fullmatch(r"[\d.]+", node.value):      # a bare number is an argument, not prose
            yield node.lineno, node.value


def quoted(tree: ast.Module) -> set:
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "QUOTED" for t in node.targets):
            return set(ast.literal_eval(node.value))
    return set()


def uncomputed_numbers(source: str) -> list:
    tree = ast.parse(source)
    allowed = quoted(tree)
    bad = []
    for line, text in literal_texts(tree):
        for q in sorted(allowed, key=len, reverse=True):
            text = text.replace(q, " ")
        masked = CITATION.sub(lambda m: " " * len(m.group()), PLACEHOLDER.sub(" ", text))
        masked = MATH.sub(lambda m: re.sub(r"\d", " ", m.group()), masked)
        bad += [(line, n, text) for n in NUMBER.findall(masked)]
    return bad


@pytest.mark.parametrize("path", ROWS, ids=lambda p: p.name)
def test_no_row_text_holds_a_number_the_run_did_not_compute(path):
    bad = uncomputed_numbers(path.read_text())
    assert not bad, "\n".join(f"{path.name}:{ln}: {n!r} in {t!r}" for ln, n, t in bad)


def test_the_scan_catches_typed_numbers_and_passes_formatted_ones():
    planted = ('def row(fast, out=""):\n'
               '    T, worst = 10, 0.5\n'
               '    return dict(reference=f"§11.4, Eq. 11.5.1 (Kakade 2001), T = {T}, x_(T−2), 1/T, float64",\n'
               '                measured=f"error {worst:.1e} (seeds 0–4 ranged 5,947–10,284)",\n'
               '                note="it did here between 1 and 2 iterations")\n')
    found = [n for _, n, _ in uncomputed_numbers(planted)]
    assert sorted(found) == sorted(["0", "4", "5,947", "10,284", "1", "2"]), found
    assert uncomputed_numbers('QUOTED = ("−20.79",)\nx = f"the lecture\'s −20.79 at {1}"\n') == []


# --- the report's provenance ---------------------------------------------------------------------

def test_the_header_names_commit_dirty_date_versions_and_machine(monkeypatch):
    from pgjax.runner import machine
    from pgjax.studies.reproduce import provenance
    rec = provenance.record(["--fast", "--out", "r"], fast=True)
    assert rec["command"] == "pgjax reproduce --fast --out r" and rec["hardware"]["machine_speed"] is None
    text = provenance.header(rec)
    assert rec["commit"] and f"`{rec['commit'][:12]}`" in text                  # the tests run from a checkout
    assert rec["date"] in text and f"jax {rec['versions']['jax']}" in text and "hardware: " in text
    monkeypatch.setattr(machine, "git_state", lambda path: {"commit": "0123456789abcdef", "dirty": True})
    assert "`0123456789ab` with uncommitted changes" in provenance.header(provenance.record([], fast=True))
    monkeypatch.setattr(provenance, "source_state", lambda: {"commit": None, "dirty": None})
    assert "from an installed copy" in provenance.header(provenance.record([], fast=True))


def test_the_committed_report_is_a_full_run_at_a_clean_commit():
    text = (pathlib.Path(__file__).resolve().parents[1] / "docs" / "reproduce" / "REPORT.md").read_text()
    head = text.split("| claim |")[0]
    assert re.search(r"Written by `pgjax reproduce --out \S+` at commit `[0-9a-f]{12}` \(clean tree\)", head), head
    assert "machine speed" in head and "not measured" not in head and "Mode: full" in text
