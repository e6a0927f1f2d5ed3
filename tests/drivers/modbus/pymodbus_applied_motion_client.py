#!/usr/bin/python3
"""pymodbus as the master of gonio-sim's Applied Motion twin: an independent Modbus client
written from ../shared/real-devices.md section 1 (not from the profile files): reads the alarm
(40001) and status (40002) words, enables the motor (ME 0x9F), writes DI and an FP (0x67) move,
and checks that the immediate absolute position (40007-08, high word first) advances to DI.

Usage: pymodbus_applied_motion_client.py --port P [--unit 1] [--distance 20000]
Prints "PASS" and exits 0, or prints "FAIL <why>" and exits 1.
"""
import argparse
import sys
import time

from pymodbus.client import ModbusTcpClient

ALARM, STATUS, POSITION, DI, OPCODE = 0, 1, 6, 30, 124
FP, ME = 0x67, 0x9F
ENABLED, IN_POSITION, MOVING = 1, 8, 16


def fail(why):
    print(f"FAIL {why}", flush=True)
    sys.exit(1)


def i32(high, low):
    value = (high << 16) | low
    return value - (1 << 32) if value & 0x80000000 else value


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--unit", type=int, default=1)
    parser.add_argument("--distance", type=int, default=20000)
    args = parser.parse_args()
    client = ModbusTcpClient("127.0.0.1", port=args.port, timeout=2)
    if not client.connect():
        fail("no connection")

    def read(address, count):
        r = client.read_holding_registers(address, count, slave=args.unit)
        if r.isError():
            fail(f"read {address} x{count}: {r}")
        return r.registers

    alarm, status = read(ALARM, 2)
    if alarm != 0:
        fail(f"alarm word {alarm:#06x} at power-up")
    if status & ENABLED:
        fail(f"status {status:#06x}: the drive powers up disabled")
    if client.write_register(OPCODE, ME, slave=args.unit).isError():
        fail("ME refused")
    if not read(STATUS, 1)[0] & ENABLED:
        fail("ME did not enable the motor")
    start = i32(*read(POSITION, 2))
    target = start + args.distance
    if client.write_registers(DI, [(target >> 16) & 0xFFFF, target & 0xFFFF], slave=args.unit).isError():
        fail("DI write refused")
    if client.write_register(OPCODE, FP, slave=args.unit).isError():
        fail("FP refused")
    seen = [start]
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        words = read(ALARM, 8)
        status, position = words[STATUS], i32(words[POSITION], words[POSITION + 1])
        seen.append(position)
        if words[ALARM]:
            fail(f"alarm {words[ALARM]:#06x} during the move")
        if not status & MOVING and status & IN_POSITION:
            break
    else:
        fail(f"still moving; positions {seen[:5]}..{seen[-3:]}")
    if seen[-1] != target:
        fail(f"ended at {seen[-1]}, DI was {target}")
    if any(b < a for a, b in zip(seen, seen[1:])):
        fail(f"the position went back during the move: {seen}")
    if len(set(seen)) < 3:
        fail(f"no intermediate position seen: {seen}")
    print("PASS", flush=True)
    client.close()


if __name__ == "__main__":
    main()
