"""``python -m hil``: run firmware and plant together, in one process or over a CAN bus.

Each subcommand lives in its own module, which provides ``add_arguments(parser)`` and
``run(args) -> int``; this file only dispatches.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

SUBCOMMANDS = {
    # name: (module, help)
    "sim": ("hil.sim_command", "closed loop in one process, no bus"),
    "list": ("hil.list_command", "list the scenarios"),
    "run": ("hil.run_command", "firmware and plant as processes on a CAN bus"),
    "busload": ("hil.busload", "CAN bus load of the DBC at the loop rate"),
    "faults": ("hil.faults_command", "the fault campaign: every fault, several moments, each law"),
    "fuzz": ("hil.fuzz_command", "fuzz the firmware's frame handler and the valve driver"),
    "console": ("hil.console_command", "the operator's console in the browser (--sim: with a simulated bench)"),
    "identify": ("hil.identify_command", "commissioning: identify the valve, fluid, friction and load under the supervisor"),
    "report": ("hil.report_command", "the seed's study reproduced and ours beside it: one HTML page"),
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; only ``command``'s module is imported (each pulls in what its work needs, scipy
    or matplotlib among them: a few seconds for all of them at every start)."""
    parser = argparse.ArgumentParser(prog="python -m hil", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        cmd = sub.add_parser(name, help=help_text, description=help_text)
        if name != command:
            continue
        module = importlib.import_module(module_name)
        module.add_arguments(cmd)
        cmd.set_defaults(handler=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    command = next((a for a in argv if not a.startswith("-")), None)  # the subcommand, if one is named
    args = build_parser(command if command in SUBCOMMANDS else None).parse_args(argv)
    try:
        return args.handler(args)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `python -m hil list | head`: the reader has gone, nothing to say
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
