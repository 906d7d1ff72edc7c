"""``pgjax list``: the env table, the method table, the refused pairs (and the presets, the settings)."""
from __future__ import annotations

from pgjax import envs
from pgjax.registry import methods, presets, settings


def add_parsers(sub) -> None:
    ls = sub.add_parser("list", help="list envs, methods and presets",
                        description="List envs, methods, refused pairs (and presets).")
    ls.add_argument("--presets", action="store_true", help="also print the presets table")
    ls.add_argument("--settings", action="store_true",
                    help="also print the settings table (type, generic default, accepted values, who reads each)")
    ls.set_defaults(run=lambda a: print(list_text(a.presets, a.settings)) or 0)


def list_text(presets_too: bool = False, settings_too: bool = False) -> str:
    """What ``pgjax list`` prints: the env table (rows registered in this process included; names
    registered with Brax that have no row yet on one line), the method table, each env's refused
    methods (and the presets and settings tables when asked)."""
    lines = ["envs:"]
    for name, e in envs.ENVS.items():
        backends = f"; backends: {', '.join(e.backends)}" if e.backends else ""
        policy = e.policy.__name__.removesuffix("_for")
        lines.append(f"  {name:25s} {e.help}\n  {'':25s} actions: {e.action_space}; policy: {policy}{backends}")
    later = envs.brax_registered()
    if later:
        lines.append(f"  also registered with Brax (each gets a row when first used): {', '.join(later)}")
    lines.append("methods (--method):")
    for name, m in methods.METHODS.items():
        lines.append(f"  {name:14s} {m.help} — {m.lecture}")
    lines.append("refused pairs:")
    for env in envs.ENVS:
        for name in methods.METHODS:
            why = methods.refusal(name, env)
            if why:
                lines.append(f"  {env} × {name}: {why}")
    if presets_too:
        lines += ["presets:", presets.markdown_table()]
    if settings_too:
        lines += ["settings:", settings.markdown_table(methods.METHODS)]
    return "\n".join(lines)
