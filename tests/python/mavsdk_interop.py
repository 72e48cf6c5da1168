"""A ground station written with MAVSDK (the Dronecode SDK, an independent
MAVLink implementation) against a strict swarmpilot-sitl vehicle.

Usage: mavsdk_interop.py PORT SPEEDUP

PORT is the vehicle's port (the SITL's base port + its index). Checks, and
exits non-zero with a message on the first failure: the vehicle is found;
its health reports a global position and a home once its pre-arm checks
pass; it arms and takes off to 10 m (Action); MAVSDK's offboard plugin,
which pre-streams setpoints, flies it 2 m/s north (Offboard.start with a
velocity setpoint); Offboard.stop (LOITER on ArduPilot) is accepted on the
armed vehicle; it lands and disarms (Action.land).
"""
import asyncio
import sys
import time

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

PORT, SPEEDUP = int(sys.argv[1]), float(sys.argv[2])
DEADLINE = time.time() + 90


def fail(msg):
    print("FAIL:", msg, flush=True)
    sys.exit(1)


async def until(what, check, timeout_s):
    end = min(time.time() + timeout_s, DEADLINE)
    while time.time() < end:
        if await check():
            return
        await asyncio.sleep(0.05)
    fail(what)


async def main():
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as m:
        await m.add_any_connection(f"udpin://127.0.0.1:{PORT}")
        system = await m.first_autopilot(timeout_s=15.0)
        if system is None:
            fail("no autopilot found")
        tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)

        async def healthy():
            h = await tel.health()
            return h.is_global_position_ok and h.is_home_position_ok

        await until("no global position and home", healthy, 30.0)
        print("healthy", flush=True)
        await act.set_takeoff_altitude(10.0)

        async def armed():
            try:
                await act.arm()
                return True
            except Exception as e:  # not ready yet: retried
                print("arm:", e, flush=True)
                return False

        await until("never armed", armed, 20.0)
        await act.takeoff()

        async def at_altitude():
            return (await tel.position()).relative_altitude_m > 9.9

        await until("never reached 10 m", at_altitude, 30.0)
        print("airborne", flush=True)
        start = await tel.position_velocity_ned()
        await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await off.start()
        await off.set_velocity_ned(VelocityNedYaw(2.0, 0.0, 0.0, 0.0))
        await asyncio.sleep(3.0 / SPEEDUP + 0.3)
        now = await tel.position_velocity_ned()
        dn = now.position.north_m - start.position.north_m
        de = now.position.east_m - start.position.east_m
        if dn < 2.0 or abs(de) > 0.3:
            fail(f"2 m/s north moved it by north {dn:.2f} m, east {de:.2f} m")
        print(f"offboard: moved north {dn:.2f} m, east {de:.2f} m", flush=True)
        await off.stop()
        await act.land()

        async def disarmed():
            return not await tel.armed()

        await until("never landed and disarmed", disarmed, 40.0)
        print("OK", flush=True)


asyncio.run(main())
