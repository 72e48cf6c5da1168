"""A ground station written with pymavlink (an independent MAVLink
implementation) against swarmpilot-sitl.

Usage: gcs_interop.py BASE_PORT N_VEHICLES SPEEDUP

Checks, and exits non-zero with a message on the first failure:
1. every vehicle's HEARTBEAT arrives with system id i + 1 (a quadrotor);
2. vehicle 2 passes its pre-arm checks (SYS_STATUS), switches to GUIDED
   (MAV_CMD_DO_SET_MODE, ACCEPTED), arms, and takes off (ACCEPTED) to 10 m
   (its altitude estimate: within 5 cm);
3. a velocity setpoint (SET_POSITION_TARGET_LOCAL_NED, type_mask 0x0DC7,
   2 m/s north) moves its LOCAL_POSITION_NED north, not east;
4. bogus commands (one in the common dialect, one outside it) get
   COMMAND_ACK MAV_RESULT_UNSUPPORTED;
5. AUTOPILOT_VERSION comes back for MAV_CMD_REQUEST_MESSAGE;
6. PARAM_REQUEST_READ by name answers GUID_TIMEOUT = 3 s.
"""
import os
import sys
import time

os.environ["MAVLINK20"] = "1"  # before importing pymavlink
from pymavlink import mavutil  # noqa: E402

BASE, N, SPEEDUP = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
DEADLINE = time.time() + 60


def fail(msg):
    print("FAIL:", msg, flush=True)
    sys.exit(1)


def recv(conn, kind, cond=lambda m: True, timeout=10.0):
    end = min(time.time() + timeout, DEADLINE)
    while time.time() < end:
        m = conn.recv_match(type=kind, blocking=True, timeout=0.2)
        if m is not None and cond(m):
            return m
    return None


conns = [
    mavutil.mavlink_connection(f"udpin:127.0.0.1:{BASE + i}", source_system=255, source_component=190)
    for i in range(N)
]

# 1. Heartbeats with the right system ids.
for i, c in enumerate(conns):
    hb = recv(c, "HEARTBEAT")
    if hb is None:
        fail(f"no heartbeat on port {BASE + i}")
    if hb.get_srcSystem() != i + 1 or hb.get_srcComponent() != 1:
        fail(f"port {BASE + i}: heartbeat from {hb.get_srcSystem()}/{hb.get_srcComponent()}")
    if hb.type != mavutil.mavlink.MAV_TYPE_QUADROTOR:
        fail(f"vehicle {i + 1} is type {hb.type}")
print("heartbeats:", [i + 1 for i in range(N)], flush=True)

v = conns[1]
SYS = 2


def gcs_heartbeat():
    v.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)


def command(cmd, *params, expect=mavutil.mavlink.MAV_RESULT_ACCEPTED):
    p = list(params) + [0.0] * (7 - len(params))
    for _ in range(5):
        v.mav.command_long_send(SYS, 1, cmd, 0, *p)
        ack = recv(v, "COMMAND_ACK", lambda m: m.command == cmd, timeout=1.0)
        if ack is not None:
            if ack.result != expect:
                fail(f"command {cmd}: result {ack.result}, expected {expect}")
            return ack
    fail(f"no COMMAND_ACK for command {cmd}")


# 2. Wait for the pre-arm checks (SYS_STATUS), then guided (ArduCopter
#    mode 4), arm, take off.
PREARM = mavutil.mavlink.MAV_SYS_STATUS_PREARM_CHECK
ready = recv(
    v,
    "SYS_STATUS",
    lambda m: m.onboard_control_sensors_present & PREARM and m.onboard_control_sensors_health & PREARM,
    timeout=20.0,
)
if ready is None:
    fail("vehicle 2 never passed its pre-arm checks")
gcs_heartbeat()
command(mavutil.mavlink.MAV_CMD_DO_SET_MODE, mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
if recv(v, "HEARTBEAT", lambda m: m.custom_mode == 4) is None:
    fail("vehicle 2 never reported GUIDED")
command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
if recv(v, "HEARTBEAT", lambda m: m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED) is None:
    fail("vehicle 2 never reported armed")
command(mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10.0)
end = time.time() + 20
pos = None
while time.time() < end:
    gcs_heartbeat()
    pos = recv(v, "LOCAL_POSITION_NED", timeout=1.0)
    if pos is not None and pos.z < -9.95:  # takeoff complete
        break
else:
    fail(f"vehicle 2 did not reach 10 m: {pos}")
print(f"airborne at z = {pos.z:.2f} m", flush=True)

# 3. Velocity setpoint, 2 m/s north, for 2 simulated seconds.
start = pos
t_end = time.time() + 2.0 / SPEEDUP + 0.3
while time.time() < t_end:
    gcs_heartbeat()
    v.mav.set_position_target_local_ned_send(
        0, SYS, 1, mavutil.mavlink.MAV_FRAME_LOCAL_NED, 0x0DC7, 0, 0, 0, 2.0, 0, 0, 0, 0, 0, 0, 0
    )
    time.sleep(0.05 / SPEEDUP + 0.01)
# The newest position: what queued up while streaming, without waiting.
now = None
while True:
    m = v.recv_match(type="LOCAL_POSITION_NED", blocking=False)
    if m is None:
        break
    now = m
if now is None:
    fail("no LOCAL_POSITION_NED after the setpoints")
dn, de = now.x - start.x, now.y - start.y
if dn < 2.0 or abs(de) > 0.2 or abs(now.vx - 2.0) > 0.05:
    fail(f"setpoint 2 m/s north moved it by north {dn:.2f} m, east {de:.2f} m, vx {now.vx:.2f}")
print(f"moved north {dn:.2f} m, east {de:.2f} m, vx {now.vx:.2f} m/s", flush=True)

# 4. A bogus command: UNSUPPORTED.
# MAV_CMD_USER_1 (in the common dialect, implemented by no one) and 42428
# (ArduPilot's DO_SEND_BANNER, outside the common dialect).
command(31010, expect=mavutil.mavlink.MAV_RESULT_UNSUPPORTED)
command(42428, expect=mavutil.mavlink.MAV_RESULT_UNSUPPORTED)
print("bogus commands: UNSUPPORTED", flush=True)

# 5. AUTOPILOT_VERSION on request.
v.mav.command_long_send(SYS, 1, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
av = recv(v, "AUTOPILOT_VERSION")
if av is None or not av.capabilities & mavutil.mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2:
    fail(f"AUTOPILOT_VERSION: {av}")
print("AUTOPILOT_VERSION capabilities", av.capabilities, flush=True)

# 6. A parameter, by name.
v.mav.param_request_read_send(SYS, 1, b"GUID_TIMEOUT", -1)
pv = recv(v, "PARAM_VALUE", lambda m: m.param_id == "GUID_TIMEOUT")
if pv is None or abs(pv.param_value - 3.0) > 1e-6:
    fail(f"PARAM_VALUE GUID_TIMEOUT: {pv}")
print("GUID_TIMEOUT =", pv.param_value, flush=True)

# Land, so that the SITL's mission ends.
command(mavutil.mavlink.MAV_CMD_NAV_LAND)
print("OK", flush=True)
