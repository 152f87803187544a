"""MAVLink checks with pymavlink, a codec that shares nothing with Petrel's.

  mavlink_peer.py vehicle PORT START_N START_E START_D
      Listens on udp PORT as a companion would, for `petrel-vehicle-sim
      --connect 127.0.0.1:PORT`, and checks that it behaves as PX4 does:
      heartbeat and mode, position at the start, offboard refused without a
      setpoint stream and for setpoints of the wrong type mask, accepted after
      1 s of velocity setpoints, arming acknowledged, the velocity flown with
      a first-order lag, hold when the setpoints stop.

  mavlink_peer.py edge PORT
      Listens on udp PORT as an autopilot would, for `petrel-edge --vehicle
      mavlink:udpout:127.0.0.1:PORT --arm`, and checks what the edge sends:
      velocity-only setpoints (type mask 0x0DC7) in MAV_FRAME_LOCAL_NED at
      >= 10 Hz, offboard asked for (custom main mode 6) only after >= 1 s of
      them, then arming; it accepts both.

Prints one JSON line with what it measured; exits non-zero on a failed check.
"""
import json
import math
import sys
import time

from pymavlink import mavutil

m2 = mavutil.mavlink
VELOCITY_ONLY = 0x0DC7
POSITION_ONLY = 0x0DF8


def fail(msg):
    print(json.dumps({"ok": False, "error": msg}))
    sys.exit(1)


def px4_mode(hb):
    return (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF


def wait(conn, kind, timeout, cond=lambda m: True):
    end = time.time() + timeout
    while time.time() < end:
        m = conn.recv_match(type=kind, blocking=True, timeout=max(0.01, end - time.time()))
        if m is not None and cond(m):
            return m
    return None


def stream(conn, seconds, vx=0.0, mask=VELOCITY_ONLY, frame=m2.MAV_FRAME_LOCAL_NED):
    end = time.time() + seconds
    while time.time() < end:
        conn.mav.set_position_target_local_ned_send(
            0, conn.target_system, conn.target_component, frame, mask, 0, 0, 0, vx, 0, 0, 0, 0, 0, 0, 0
        )
        # Drain what came meanwhile.
        while conn.recv_match(blocking=False) is not None:
            pass
        time.sleep(0.05)


def command(conn, cmd, *params):
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(conn.target_system, conn.target_component, cmd, 0, *p)
    ack = wait(conn, "COMMAND_ACK", 2.0, lambda a: a.command == cmd)
    if ack is None:
        fail(f"no COMMAND_ACK for command {cmd}")
    return ack.result


def vehicle(port, start):
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1, source_component=191)
    hb = conn.wait_heartbeat(timeout=10)
    if hb is None:
        fail("no heartbeat from the vehicle")
    if hb.type != m2.MAV_TYPE_QUADROTOR or hb.autopilot != m2.MAV_AUTOPILOT_PX4:
        fail(f"heartbeat type {hb.type} autopilot {hb.autopilot}")
    if px4_mode(hb) != (4, 3) or hb.base_mode & m2.MAV_MODE_FLAG_SAFETY_ARMED:
        fail(f"starts in mode {px4_mode(hb)}, base_mode {hb.base_mode}: expected hold, disarmed")
    pos = wait(conn, "LOCAL_POSITION_NED", 2.0)
    if pos is None or max(abs(pos.x - start[0]), abs(pos.y - start[1]), abs(pos.z - start[2])) > 1e-3:
        fail(f"position {pos} is not the start {start}")
    out = {"ok": True}
    # No stream: offboard refused.
    out["offboard_without_stream"] = command(conn, m2.MAV_CMD_DO_SET_MODE, m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6)
    if out["offboard_without_stream"] == m2.MAV_RESULT_ACCEPTED:
        fail("offboard accepted without a setpoint stream")
    # A stream of position setpoints (the wrong mask): refused too.
    stream(conn, 1.3, mask=POSITION_ONLY)
    out["offboard_wrong_mask"] = command(conn, m2.MAV_CMD_DO_SET_MODE, m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6)
    if out["offboard_wrong_mask"] == m2.MAV_RESULT_ACCEPTED:
        fail("offboard accepted on position setpoints")
    # A stream in the body frame: refused too.
    stream(conn, 1.3, frame=m2.MAV_FRAME_BODY_NED)
    out["offboard_wrong_frame"] = command(conn, m2.MAV_CMD_DO_SET_MODE, m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6)
    if out["offboard_wrong_frame"] == m2.MAV_RESULT_ACCEPTED:
        fail("offboard accepted on body-frame setpoints")
    # 1.2 s of velocity setpoints: accepted, then arming.
    stream(conn, 1.2)
    out["offboard"] = command(conn, m2.MAV_CMD_DO_SET_MODE, m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6)
    out["arm"] = command(conn, m2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    if out["offboard"] != m2.MAV_RESULT_ACCEPTED or out["arm"] != m2.MAV_RESULT_ACCEPTED:
        fail(f"offboard {out['offboard']}, arm {out['arm']}")
    hb = wait(conn, "HEARTBEAT", 3.0, lambda h: px4_mode(h)[0] == 6)
    if hb is None or not hb.base_mode & m2.MAV_MODE_FLAG_SAFETY_ARMED:
        fail("the heartbeat does not show offboard, armed")
    # 1 m/s north for 2 s: x grows by v (T - tau (1 - exp(-T/tau))).
    p0 = wait(conn, "LOCAL_POSITION_NED", 1.0)
    t0 = time.time()
    stream(conn, 2.0, vx=1.0)
    p1 = wait(conn, "LOCAL_POSITION_NED", 1.0)
    T = time.time() - t0
    out["moved_north"] = p1.x - p0.x
    out["expected"] = T - 0.15 * (1 - math.exp(-T / 0.15))
    if abs(out["moved_north"] - out["expected"]) > 0.25 or abs(p1.y - p0.y) > 0.01:
        fail(f"moved {p1.x - p0.x:.3f} m north and {p1.y - p0.y:.3f} m east, expected {out['expected']:.3f} north")
    # Setpoints stop: hold after COM_OF_LOSS_T (1 s).
    stopped = time.time()
    hb = wait(conn, "HEARTBEAT", 4.0, lambda h: px4_mode(h) == (4, 3))
    if hb is None:
        fail("no failsafe to hold after the setpoints stopped")
    out["hold_after_s"] = time.time() - stopped
    print(json.dumps(out))


def edge(port):
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=1, source_component=1)
    # The edge says hello first (it is on udpout); answer as an autopilot.
    hello = wait(conn, "HEARTBEAT", 15.0)
    if hello is None or hello.type != m2.MAV_TYPE_ONBOARD_CONTROLLER:
        fail(f"no onboard-controller heartbeat from the edge: {hello}")
    mode = (4, 3)
    armed = False
    last_hb = 0.0
    first_setpoint = None
    setpoints = 0
    out = {"ok": True}
    end = time.time() + 15
    while time.time() < end:
        now = time.time()
        if now - last_hb > 0.2:
            custom = (mode[0] << 16) | (mode[1] << 24)
            base = m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (m2.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
            conn.mav.heartbeat_send(m2.MAV_TYPE_QUADROTOR, m2.MAV_AUTOPILOT_PX4, base, custom, m2.MAV_STATE_STANDBY)
            conn.mav.local_position_ned_send(int(now * 1000) % 2**32, 1.0, 2.0, -2.0, 0, 0, 0)
            last_hb = now
        m = conn.recv_match(blocking=True, timeout=0.05)
        if m is None:
            continue
        t = m.get_type()
        if t == "SET_POSITION_TARGET_LOCAL_NED":
            if m.type_mask != VELOCITY_ONLY:
                fail(f"type_mask {m.type_mask:#06x}, expected {VELOCITY_ONLY:#06x}")
            if m.coordinate_frame != m2.MAV_FRAME_LOCAL_NED:
                fail(f"coordinate_frame {m.coordinate_frame}, expected MAV_FRAME_LOCAL_NED")
            if m.target_system != 1:
                fail(f"target_system {m.target_system}")
            if any(not math.isfinite(v) for v in (m.vx, m.vy, m.vz)):
                fail("a setpoint that is not finite")
            if first_setpoint is None:
                first_setpoint = now
            setpoints += 1
            out["last_setpoint"] = [m.vx, m.vy, m.vz]
        elif t == "COMMAND_LONG":
            if m.command == m2.MAV_CMD_DO_SET_MODE and int(m.param2) == 6:
                if first_setpoint is None or now - first_setpoint < 1.0:
                    fail("offboard asked for before 1 s of setpoints")
                out["offboard_after_s"] = now - first_setpoint
                out["rate_hz"] = setpoints / (now - first_setpoint)
                mode = (6, 0)
            elif m.command == m2.MAV_CMD_COMPONENT_ARM_DISARM and m.param1 == 1:
                if mode[0] != 6:
                    fail("arming asked for before offboard")
                armed = True
                out["armed"] = True
            conn.mav.command_ack_send(m.command, m2.MAV_RESULT_ACCEPTED)
            if armed:
                break
    if not out.get("armed"):
        fail(f"no offboard and arming within 15 s ({setpoints} setpoints)")
    if out["rate_hz"] < 10:
        fail(f"setpoints at {out['rate_hz']:.1f} Hz, PX4 needs a steady stream (>= 10 Hz here)")
    print(json.dumps(out))


if __name__ == "__main__":
    if sys.argv[1] == "vehicle":
        vehicle(int(sys.argv[2]), [float(x) for x in sys.argv[3:6]])
    elif sys.argv[1] == "edge":
        edge(int(sys.argv[2]))
    else:
        fail(f"unknown check {sys.argv[1]}")
