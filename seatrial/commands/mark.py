"""``seatrial mark "GNSS interference on the ECDIS" [--label L]``: a mark into the running recording."""

from __future__ import annotations

NAME = "mark"
HELP = "send a mark (an annotation at this moment) to the running `seatrial record`"
ORDER = 11
DESCRIPTION = (
    "Mark this moment in the recording that `seatrial record` is making (from another terminal): "
    "the recorder writes it on /annotations at its GNSS-disciplined time of receipt, with who made it "
    "and when. It reaches the recorder through a socket only this user can reach."
)


def add_arguments(parser) -> None:
    parser.add_argument("text", help="what happened")
    parser.add_argument("--label", default="note", help="machine-readable label (default note)")
    parser.add_argument("--socket", default=None, metavar="PATH",
                        help="the recorder's socket (default: the one recorder of this user that is running)")


def run(args) -> int:
    import sys

    from recorder.marks import send_mark

    reply = send_mark(args.text, args.label, args.socket)
    print(f"marked ({reply['id']}): {args.label}: {args.text}", file=sys.stderr)
    return 0
