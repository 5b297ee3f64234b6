"""`lprf bag record | play | info`."""

from __future__ import annotations

from pathlib import Path

from lprf.errors import LprfError

from .storage import BagReader

# Subcommand groups other packages extend (lprf_camera adds `bag from-folder`).
GROUPS = {}


def register(sub):
    bag = sub.add_parser("bag", help="record, play and inspect rosbag2-compatible MCAP bags")
    bagsub = bag.add_subparsers(dest="bag_command", metavar="BAG_COMMAND")
    bagsub.required = True
    GROUPS["bag"] = bagsub

    rec = bagsub.add_parser("record", help="record topics of the live graph into a bag folder")
    rec.add_argument("topics", nargs="*", help="topics to record (default: all but /rosout and /parameter_events)")
    rec.add_argument("-o", "--out", required=True, help="bag folder to create")
    rec.add_argument("--duration", type=float, help="stop after this many seconds")
    rec.add_argument("--max-messages", type=int, help="stop after this many messages")
    rec.add_argument(
        "--compression",
        choices=("none", "zstd", "lz4"),
        default="none",
        help="MCAP chunk compression (none keeps up with 5 MP streams)",
    )
    rec.set_defaults(handler=run_record)

    play = bagsub.add_parser("play", help="publish a bag's messages on the live graph")
    play.add_argument("bag")
    play.add_argument("--topics", nargs="+", help="only these topics")
    timing = play.add_mutually_exclusive_group()
    timing.add_argument("--rate", type=float, default=1.0, help="timing factor (2: twice as fast; default 1)")
    timing.add_argument(
        "--drain",
        action="store_true",
        help="as fast as every subscriber acknowledges each message (reliable, nothing lost)",
    )
    play.add_argument("--loop", action="store_true", help="play again and again until interrupted")
    play.add_argument(
        "--remap",
        nargs="+",
        default=[],
        metavar="FROM:=TO",
        help="publish the bag's topic FROM on TO, e.g. /lprf/calibration/collected:=/lprf/calibration/frame",
    )
    play.add_argument(
        "--wait-for-subscribers",
        type=int,
        default=0,
        metavar="N",
        help="start only when every played topic has N subscribers",
    )
    play.set_defaults(handler=run_play)

    cmp = bagsub.add_parser("compare", help="check that bag B holds the same messages as bag A, per topic")
    cmp.add_argument("a")
    cmp.add_argument("b")
    cmp.set_defaults(handler=run_compare)

    info = bagsub.add_parser("info", help="what a bag holds")
    info.add_argument("bag")
    info.set_defaults(handler=run_info)


def run_record(args):
    from .ros import record

    if Path(args.out).exists():
        raise LprfError(f"{args.out} exists already; choose another output folder or remove it")
    writer = record(args.out, args.topics or None, args.duration, args.max_messages, args.compression)
    print(f"recorded {writer.message_count} message(s) into {args.out}")
    for t in writer.topics.values():
        print(f"  {t.name:40s} {t.type:36s} {t.message_count:8d}")


def run_play(args):
    from .ros import play

    if args.rate <= 0:
        raise LprfError(f"--rate {args.rate}: give a positive factor, or --drain for as fast as possible")
    from rclpy.exceptions import NameValidationException
    from rclpy.validate_full_topic_name import validate_full_topic_name

    remap = {}
    for rule in args.remap:
        source, sep, target = rule.partition(":=")
        try:
            reason = "" if sep and validate_full_topic_name(source) and validate_full_topic_name(target) else "no :="
        except NameValidationException as exc:
            reason = str(exc).splitlines()[0]
        if reason:
            raise LprfError(f"--remap {rule!r}: write FROM:=TO with absolute topic names, e.g. /a:=/b ({reason})")
        remap[source] = target
    targets = [remap.get(t, t) for t in (args.topics or BagReader(args.bag).topics)]
    if len(set(targets)) < len(targets):
        raise LprfError(
            f"--remap would publish two of the bag's topics on one ({', '.join(sorted(targets))}); "
            "remap to a topic of its own"
        )
    reader, published = play(args.bag, args.topics, args.rate, args.drain, args.loop, args.wait_for_subscribers, remap)
    print(f"played {sum(published.values())} message(s) from {args.bag}")
    for topic, count in published.items():
        print(f"  {topic:40s} {reader.topics[topic].type:36s} {count:8d}")


def run_info(args):
    reader = BagReader(args.bag)
    count = 0
    first = last = None
    size = 0
    for f in reader.files:
        size += f.stat().st_size
    for msg in reader.messages():  # reads every message, so corruption anywhere is reported
        count += 1
        first = msg.log_time if first is None else min(first, msg.log_time)
        last = msg.log_time if last is None else max(last, msg.log_time)
    duration = 0.0 if first is None else (last - first) / 1e9
    print(f"bag:      {reader.path}")
    print(f"files:    {', '.join(f.name for f in reader.files)} ({size / 1e6:.1f} MB)")
    print(f"messages: {count}")
    print(f"duration: {duration:.3f} s")
    print("topics:")
    for t in sorted(reader.topics.values(), key=lambda t: t.name):
        print(f"  {t.name:40s} {t.type:36s} {t.message_count:8d}")


def run_compare(args):
    from .ros import compare

    result = compare(args.a, args.b)
    print(f"{'topic':40s} {'A':>8s} {'B':>8s}  same")
    for topic, (na, nb, same) in result.items():
        print(f"{topic:40s} {na:8d} {nb:8d}  {'yes' if same else 'NO'}")
    if not all(same for _, _, same in result.values()):
        raise LprfError(f"{args.b} differs from {args.a}")
