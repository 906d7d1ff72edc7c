"""The README's generated tables: ``python -m pgjax.registry.tables`` rewrites the blocks between
``<!-- NAME:begin -->`` and ``<!-- NAME:end -->`` from the method, env and presets tables
(``tests/test_methods.py`` fails when README.md and the tables drift apart)."""
from __future__ import annotations

import re
import sys

from pgjax import envs
from pgjax.registry import methods, presets


def envs_table() -> str:
    """The README's env table, generated from ``pgjax.envs.ENVS``."""
    rows = ["| `--env` | what | actions | policy | backends | refused methods |", "|---|---|---|---|---|---|"]
    for name, e in envs.ENVS.items():
        refused = [m for m in methods.METHODS if methods.refusal(m, name)]
        rows.append(f"| `{name}` | {e.help} | {e.action_space} | {e.policy.__name__.removesuffix('_for')} "
                    f"| {', '.join(e.backends) or '—'} | {', '.join(refused) or '—'} |")
    return "\n".join(rows)


def blocks() -> dict:
    return {"methods-table": methods.markdown_table(), "envs-table": envs_table(),
            "presets-table": presets.markdown_table(), "presets-by-method": presets.by_method_table()}


def render(text: str) -> str:
    """``text`` with every generated block replaced by its current content."""
    for name, body in blocks().items():
        pattern = re.compile(rf"(<!-- {name}:begin -->\n).*?(<!-- {name}:end -->)", re.S)
        if not pattern.search(text):
            raise ValueError(f"no <!-- {name}:begin/end --> markers in the text")
        text = pattern.sub(lambda m: m.group(1) + body + "\n" + m.group(2), text)
    return text


def main(path: str = "README.md") -> int:
    with open(path) as f:
        text = f.read()
    new = render(text)
    if new != text:
        with open(path, "w") as f:
            f.write(new)
        print(f"updated {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
