"""`lprf table sim`: a simulated MARS 8 on a pseudo-terminal, for trying the table node without hardware."""

from __future__ import annotations


def register(sub):
    table = sub.add_parser("table", help="the rotary table")
    tsub = table.add_subparsers(dest="table_command", metavar="TABLE_COMMAND")
    tsub.required = True
    sim = tsub.add_parser(
        "sim",
        help="run a simulated PiKRON MARS 8 on a pty linked from --link",
        description="Runs the simulator until interrupted. Lines on standard input inject faults: "
        "unplug, replug, fail, stall, garbage, silence, recover; `received` prints the "
        "command lines received so far.",
    )
    sim.add_argument("--link", required=True, help="path of the symlink to the pty (give it to the node as port)")
    sim.add_argument("--counts-per-rev", type=int, default=10000)
    sim.set_defaults(handler=lambda args: _run(args))


def _run(args):
    from .mars8_sim import main

    main(["--link", args.link, "--counts-per-rev", str(args.counts_per_rev)])
