"""The command-line reference (docs/reference/cli.md), generated from the argument parser itself.

``docs_section()`` walks ``jaxwind.cli.build_parser()``: every command, every option with its
argument, default and help text, grouped as ``jaxwind COMMAND --help`` groups them. The block is
rewritten and checked by ``python studies/readme.py [--check]`` like the studies' blocks, so the page
cannot drift from the parser; ``tests/test_docs.py`` checks it both ways too.
"""

from __future__ import annotations

import argparse


def _cell(text) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def _help(action) -> str:
    text = action.help or ""
    if "%(" in text:
        text = text % {**vars(action), "prog": "jaxwind"}
    return _cell(text)


def _argument(action) -> str:
    if action.nargs == 0 or isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction,
                                                argparse._VersionAction, argparse._HelpAction)):
        return ""
    if isinstance(action, argparse.BooleanOptionalAction):
        return ""
    if action.choices is not None and not isinstance(action.choices, dict):
        return "`" + "\\|".join(str(c) for c in action.choices) + "`"
    metavar = action.metavar or (action.dest.upper() if action.option_strings else action.dest)
    if isinstance(metavar, tuple):
        metavar = " ".join(metavar)
    if action.nargs in ("+", "*"):
        metavar = f"{metavar} ..."
    return f"`{metavar}`"


def _default(action) -> str:
    d = action.default
    if d is None or d is argparse.SUPPRESS or d is False or isinstance(action, (argparse._StoreTrueAction,
                                                                               argparse._HelpAction)):
        return ""
    if isinstance(action, argparse.BooleanOptionalAction):
        return "on" if d else "off"
    if isinstance(d, (list, tuple)):
        d = ",".join(f"{v:g}" if isinstance(v, float) else str(v) for v in d)
    return f"`{d}`"


def _options(action) -> str:
    return " / ".join(f"`{s}`" for s in action.option_strings) if action.option_strings else f"`{action.dest}`"


def commands():
    """{command: its sub-parser} of ``jaxwind``, in the parser's order."""
    from jaxwind.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return parser, dict(sub.choices), {a.dest: a.help for a in sub._choices_actions}


def docs_section() -> str:
    parser, subs, helps = commands()
    out = ["Every command of `jaxwind`, and every option of each, as `jaxwind COMMAND --help` lists them "
           "(generated from `jaxwind/cli.py`'s parser). Global: `jaxwind --version` prints the version.", ""]
    out += ["| command | what it does |", "|---|---|"]
    out += [f"| [`jaxwind {name}`](#jaxwind-{name}) | {_cell(helps.get(name, ''))} |" for name in subs]
    for name, sp in subs.items():
        out += ["", f"## jaxwind {name}", "", _cell(helps.get(name, "")) + "."]
        for group in sp._action_groups:
            actions = [a for a in group._group_actions if not isinstance(a, argparse._HelpAction)]
            if not actions:
                continue
            title = group.title
            out += ["", f"**{title[0].upper() + title[1:]}**", "", "| option | argument | default | meaning |",
                    "|---|---|---|---|"]
            for a in actions:
                out.append(f"| {_options(a)} | {_argument(a)} | {_default(a)} | {_help(a)} |")
        for mx in sp._mutually_exclusive_groups:
            names = ", ".join(f"`{a.option_strings[0]}`" for a in mx._group_actions if a.option_strings)
            out += ["", f"At most one of {names}."]
    return "\n".join(out)
