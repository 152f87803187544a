"""Writes the fuzz targets' seed corpus (fuzz/corpus/<target>/): valid
messages of every kind for `messages` (the first byte picks the kind, the
second the dimension, as fuzz_targets/messages.rs reads them), the public
scenarios for `scenario`, and MAVLink frames made by pymavlink for
`mavlink`. Run it with the tools' environment:

    tools/.venv/bin/python fuzz/make_corpus.py
"""

import glob
import os
import shutil
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, os.path.join(ROOT, "tools"))

import petrel_op  # noqa: E402  (generates the protobuf classes)

pb = petrel_op.load_messages()


def header(m):
    m.header.drone_id = "d1"
    m.header.seq = 3
    m.header.stamp_us = int(time.time() * 1e6)
    m.header.time_s = 0.15


def traj(t, dim, horizon=2):
    t.dim, t.horizon, t.dt = dim, horizon, 0.1
    t.positions.extend([0.1 * k for k in range((horizon + 1) * dim)])
    t.controls.extend([0.5] * (horizon * dim))


def messages(dim):
    out = {}
    m = pb.DroneState(); header(m); m.position.extend([1.0] * dim); m.velocity.extend([0.5] * dim)
    out[0] = m
    m = pb.StateEstimate(); header(m); m.position.extend([1.0] * dim); m.age_s = 0.01
    out[1] = m
    m = pb.Detections(); header(m)
    d = m.detections.add(); d.id = 4; d.position.extend([2.0] * dim); d.radius = 0.5
    out[2] = m
    m = pb.ObstacleForecast(); header(m); m.dim, m.horizon, m.dt = dim, 2, 0.1
    o = m.obstacles.add(); o.id = 4; o.radius = 0.5; o.centers.extend([2.0] * (3 * dim)); o.sigma.extend([0.01] * 3)
    out[3] = m
    m = pb.Goal(); header(m); m.position.extend([9.0] * dim)
    out[4] = m
    m = pb.Plan(); header(m); traj(m.trajectory, dim); m.safe = True; m.planner = "petrel"
    traj(m.candidates.add(), dim)
    out[5] = m
    m = pb.VelocityCommand(); header(m); m.velocity.extend([0.3] * dim)
    out[6] = m
    m = pb.ProjectRequest(); header(m)
    p = m.problem
    p.dim, p.horizon, p.dt, p.u_max = dim, 2, 0.1, 1.0
    p.p0.extend([0.0] * dim); p.goal.extend([1.0] * dim)
    p.bounds_min.extend([-5.0] * dim); p.bounds_max.extend([5.0] * dim)
    k = p.keepouts.add(); k.centers.extend([2.0] * (3 * dim)); k.required.extend([0.9] * 3)
    s = m.settings
    s.scp_iterations, s.neighbourhood, s.position_weight, s.control_weight = 3, 2.0, 1.0, 0.1
    s.with_dynamics, s.slack_penalty, s.feasibility_tolerance = True, 1000.0, 1e-6
    s.convergence_tolerance, s.row_backoff, s.max_solver_iterations = 1e-4, 1e-3, 200
    traj(m.targets.add(), dim); m.warms.add()
    out[7] = m
    m = pb.ProjectReply(); header(m)
    r = m.reports.add(); traj(r.trajectory, dim); r.status = "solved"; r.safe = True
    out[8] = m
    out[9] = p
    out[10] = s
    return out


def reverse_messages():
    """A share of one candidate (H = 2, K = 2, a sample of 4 values) and its
    reply, as fuzz_targets/reverse.rs reads them (first byte: 0 request, 1
    reply; the reply's first payload byte also picks its rows)."""
    m = pb.ReverseRequest(); header(m)
    p = m.problem
    p.dim, p.horizon, p.dt, p.u_max = 2, 2, 0.1, 1.0
    p.p0.extend([0.0] * 2); p.goal.extend([1.0] * 2)
    p.bounds_min.extend([-5.0] * 2); p.bounds_max.extend([5.0] * 2)
    k = p.keepouts.add(); k.centers.extend([2.0] * 6); k.required.extend([0.9] * 3)
    m.settings_toml = "horizon = 2\nsteps = 2\ncandidates = 1\n"
    m.position.extend([0.0, 0.0]); m.target.extend([1.0, 1.0]); m.dt = 0.1
    m.first, m.rows = 0, 1
    m.x.extend([0.1, -0.2, 0.3, 0.0]); m.noise.extend([0.01] * 8)
    m.budget_us = 60000; m.model_sha256 = "00ff"
    g = m.guide
    g.bounds_min.extend([-5.0] * 2); g.bounds_max.extend([5.0] * 2); g.goal.extend([1.0] * 2)
    s = g.obstacles.add(); s.center.extend([2.0, 2.0]); s.radius = 0.5
    g.inflation = 0.4
    r = pb.ReverseReply(); header(r)
    r.x.extend([0.1, -0.2, 0.3, 0.0]); r.distance.append(0.5); r.safe.append(True)
    traj(r.last.add(), 2); r.projected_last.append(True); r.compute_ms = 4.2
    return {
        "request": bytes([0]) + m.SerializeToString(),
        "request-no-guide": bytes([0]) + (lambda q: (q.ClearField("guide"), q.SerializeToString())[1])(m),
        "reply": bytes([1]) + r.SerializeToString(),
    }


def main():
    c = os.path.join(HERE, "corpus")
    for dim in (2, 3):
        for kind, m in messages(dim).items():
            with open(os.path.join(c, "messages", f"kind{kind}-{dim}d"), "wb") as f:
                f.write(bytes([kind, dim - 2]) + m.SerializeToString())
    os.makedirs(os.path.join(c, "reverse"), exist_ok=True)
    for name, m in reverse_messages().items():
        with open(os.path.join(c, "reverse", name), "wb") as f:
            f.write(m)
    for path in glob.glob(os.path.join(ROOT, "scenarios", "**", "*.toml"), recursive=True):
        shutil.copy(path, os.path.join(c, "scenario", os.path.basename(path)))

    from pymavlink.dialects.v20 import common as mav

    class Sink:
        def write(self, b):
            pass

    m = mav.MAVLink(Sink(), srcSystem=1, srcComponent=1)
    frames = {
        "heartbeat": m.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, 0, 6 << 16, 4),
        "local_position_ned": m.local_position_ned_encode(1000, 1.0, 2.0, -3.0, 0.1, 0.2, 0.0),
        "setpoint": m.set_position_target_local_ned_encode(
            0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0x0DC7, 0, 0, 0, 0.5, -0.5, 0.0, 0, 0, 0, 0, 0),
        "command_long": m.command_long_encode(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0),
        "command_ack": m.command_ack_encode(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0),
    }
    for name, msg in frames.items():
        with open(os.path.join(c, "mavlink", name), "wb") as f:
            f.write(msg.pack(m))
    print("corpus written:", {d: len(os.listdir(os.path.join(c, d))) for d in os.listdir(c)})


if __name__ == "__main__":
    main()
