#!/usr/bin/env python3
"""Petrel operator tool in Python: lists the live services, reads their
status, sets a goal -- over zenoh, with the protobuf classes generated from
proto/petrel/v1/petrel.proto.

Needs eclipse-zenoh==1.10.2, protobuf and grpcio-tools (for the generation):
    python3 -m venv tools/.venv
    tools/.venv/bin/pip install -r tools/requirements.txt
    tools/.venv/bin/python tools/petrel_op.py --connect tcp/127.0.0.1:7447 status
"""

import argparse
import json
import math
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
PROTO_DIR = os.path.join(ROOT, "proto")
PROTO = os.path.join(PROTO_DIR, "petrel", "v1", "petrel.proto")
GEN = os.path.join(HERE, "_gen")


def load_messages():
    """Generates the Python classes from the .proto when missing or older, then imports them."""
    out = os.path.join(GEN, "petrel", "v1", "petrel_pb2.py")
    if not os.path.exists(out) or os.path.getmtime(out) < os.path.getmtime(PROTO):
        from grpc_tools import protoc

        os.makedirs(GEN, exist_ok=True)
        code = protoc.main(["protoc", f"-I{PROTO_DIR}", f"--python_out={GEN}", PROTO])
        if code != 0:
            sys.exit(f"error: generating the protobuf classes from {PROTO} failed ({code})")
    sys.path.insert(0, GEN)
    from petrel.v1 import petrel_pb2

    return petrel_pb2


def open_session(args):
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(args.mode))
    if args.connect:
        conf.insert_json5("connect/endpoints", json.dumps(args.connect))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def cmd_list(session, args, pb):
    live = []
    for reply in session.liveliness().get("petrel/alive/**", timeout=args.timeout):
        if reply.ok is not None:
            parts = str(reply.ok.key_expr).split("/")
            if len(parts) >= 4:
                live.append((parts[2], "/".join(parts[3:])))
    if not live:
        print("no live services")
    for service, ident in sorted(live):
        print(f"{service:<10} {ident}")
    return 0


def statuses(session, args, pb):
    out = []
    for key in (f"petrel/{args.drone}/status/**", "petrel/svc/projector/*/status"):
        for reply in session.get(key, timeout=args.timeout):
            if reply.ok is None:
                continue
            s = pb.Status()
            try:
                s.ParseFromString(reply.ok.payload.to_bytes())
            except Exception as e:  # a malformed answer is shown, not fatal
                print(f"warning: malformed status from {reply.ok.key_expr}: {e}", file=sys.stderr)
                continue
            out.append(s)
    return sorted(out, key=lambda s: s.service)


def cmd_status(session, args, pb):
    found = statuses(session, args, pb)
    if not found:
        print(f"no status answers for drone {args.drone}")
        return 1
    for s in found:
        if args.json:
            print(json.dumps({"service": s.service, "state": s.state, "message": s.message, "stats": dict(s.stats)}))
        else:
            stats = " ".join(f"{k}={v:g}" for k, v in sorted(s.stats.items()))
            print(f"{s.service:<10} {s.state:<10} {s.message}  [{stats}]")
    return 0


def cmd_goal(session, args, pb):
    if not all(math.isfinite(x) for x in args.position):
        print(f"error: the goal must be finite, got {args.position}", file=sys.stderr)
        return 2
    g = pb.Goal()
    g.header.drone_id = args.drone
    g.header.stamp_us = int(time.time() * 1e6)
    g.position.extend(args.position)
    key = f"petrel/{args.drone}/goal/set"
    # A query the sampler answers: accepted, or refused with the reason.
    for reply in session.get(key, payload=g.SerializeToString(), timeout=args.timeout):
        if reply.ok is not None:
            print(f"sampler of {args.drone}: {reply.ok.payload.to_bytes().decode(errors='replace')}")
            return 0
        print(f"error: the sampler refused: {reply.err.payload.to_bytes().decode(errors='replace')}", file=sys.stderr)
        return 1
    print(f"error: no sampler answered {key} within {args.timeout} s", file=sys.stderr)
    return 1


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("-e", "--connect", action="append", default=[], help="zenoh endpoint (repeatable), e.g. tcp/127.0.0.1:7447")
    p.add_argument("-m", "--mode", default="client", choices=["client", "peer"], help="zenoh session mode")
    p.add_argument("--drone", default="d1", help="drone id")
    p.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for answers")
    sub = p.add_subparsers(dest="cmd", required=True)
    sub.add_parser("list", help="the live services (liveliness tokens petrel/alive/<service>/<id>)")
    st = sub.add_parser("status", help="every service's status and statistics")
    st.add_argument("--json", action="store_true")
    g = sub.add_parser("goal", help="set the goal X Y [Z] (a query the sampler answers: accepted, or refused with the reason)")
    g.add_argument("position", type=float, nargs="+")
    args = p.parse_args()
    if args.cmd == "goal" and len(args.position) not in (2, 3):
        p.error("a goal has 2 or 3 coordinates")
    pb = load_messages()
    with open_session(args) as session:
        return {"list": cmd_list, "status": cmd_status, "goal": cmd_goal}[args.cmd](session, args, pb)


if __name__ == "__main__":
    sys.exit(main())
