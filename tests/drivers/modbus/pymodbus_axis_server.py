#!/usr/bin/python3
"""An independent Modbus TCP peer for the driver tests: pymodbus (3.0.x) serving the register
profile `gonio-default` of docs/devices/gonio-default.md for several unit ids, with minimal dynamics: a
move or homing completes after a few STATUS reads and jumps to its end point.

Usage: pymodbus_axis_server.py [--port P] [--units 1,2] [--ticks N]
Prints "READY <port>" on stdout once it listens (port 0: the kernel picks one).
"""
import argparse
import asyncio
import logging

from pymodbus.datastore import ModbusServerContext, ModbusSlaveContext
from pymodbus.pdu import ExceptionResponse
from pymodbus.server.async_io import StartAsyncTcpServer

CONTROL, STATUS, TARGET, POSITION, SPEED, ACCEL, HOME_OFFSET = 0, 1, 2, 4, 6, 8, 10
WINDOW, FAULT_CODE, MOVE_COUNT, IDENT, FIRMWARE = 12, 13, 14, 100, 104
READ_ONLY = {STATUS, POSITION, POSITION + 1, FAULT_CODE, MOVE_COUNT, 100, 101, 102, 103, 104}
VALID = set(range(0, 15)) | set(range(100, 105))
MOVING, IN_POSITION, HOMED, STALL, FOLLOWING, LIMIT_LOW, LIMIT_HIGH = 1, 2, 4, 8, 16, 32, 64
HOME_SWITCH, LATCHED, REBOOTED = 128, 256, 512
FAULT_BITS = STALL | FOLLOWING | LIMIT_LOW | LIMIT_HIGH | LATCHED | REBOOTED

# Set by a refused CONTROL write, turned into an exception reply by respond() below.
pending_exception = []


def to_i32(high, low):
    value = (high << 16) | low
    return value - (1 << 32) if value & 0x80000000 else value


def from_i32(value):
    value &= 0xFFFFFFFF
    return [value >> 16, value & 0xFFFF]


class AxisContext(ModbusSlaveContext):
    """One controller: holding registers only, 0-based addresses."""

    def __init__(self, ticks):
        super().__init__(zero_mode=True)
        self.regs = {a: 0 for a in VALID}
        for i, pair in enumerate(["GO", "AX", "-1", "00"]):
            self.regs[IDENT + i] = (ord(pair[0]) << 8) | ord(pair[1])
        self.regs[FIRMWARE] = 103
        self.regs[STATUS] = REBOOTED  # power-up: position and homing are lost
        self.ticks = ticks
        self.left = 0
        self.homing = False

    def validate(self, fc_as_hex, address, count=1):
        span = range(address, address + count)
        if fc_as_hex == 3:
            return all(a in VALID for a in span)
        if fc_as_hex in (6, 16):
            return all(a in VALID and a not in READ_ONLY for a in span)
        return False

    def _i32(self, address):
        return to_i32(self.regs[address], self.regs[address + 1])

    def _tick(self):
        if not self.regs[STATUS] & MOVING:
            return
        self.left -= 1
        if self.left > 0:
            return
        status = self.regs[STATUS] & ~MOVING
        if self.homing:
            self.regs[POSITION], self.regs[POSITION + 1] = from_i32(self._i32(HOME_OFFSET))
            status |= HOMED | IN_POSITION
        else:
            self.regs[POSITION], self.regs[POSITION + 1] = from_i32(self._i32(TARGET))
            status |= IN_POSITION
        self.homing = False
        self.regs[STATUS] = status

    def getValues(self, fc_as_hex, address, count=1):
        if address <= STATUS < address + count:
            self._tick()
        return [self.regs[a] for a in range(address, address + count)]

    def _control(self, code):
        status = self.regs[STATUS]
        if code == 1 or code == 2:
            if status & LATCHED or self.homing:
                pending_exception.append(6)  # slave device busy
                return
            self.regs[CONTROL] = code
            self.homing = code == 2
            self.left = self.ticks
            status = (status | MOVING) & ~IN_POSITION
            if code == 1:
                self.regs[MOVE_COUNT] = (self.regs[MOVE_COUNT] + 1) & 0xFFFF
            else:
                status &= ~HOMED
        elif code in (3, 5):
            self.regs[CONTROL] = code
            self.homing = False
            status &= ~MOVING
            if self._i32(POSITION) == self._i32(TARGET):
                status |= IN_POSITION
        elif code == 4:
            self.regs[CONTROL] = code
            status &= ~FAULT_BITS
            self.regs[FAULT_CODE] = 0
        else:
            pending_exception.append(3)  # illegal data value
            return
        self.regs[STATUS] = status

    def setValues(self, fc_as_hex, address, values):
        for offset, value in enumerate(values):
            if address + offset == CONTROL:
                self._control(value)
            else:
                self.regs[address + offset] = value


def respond(response):
    if pending_exception:
        code = pending_exception.pop()
        pending_exception.clear()
        refused = ExceptionResponse(response.function_code, code)
        refused.transaction_id = response.transaction_id
        refused.unit_id = response.unit_id
        return refused, False
    return response, False


async def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--port", type=int, default=0)
    parser.add_argument("--units", default="1,2")
    parser.add_argument("--ticks", type=int, default=2)
    args = parser.parse_args()
    units = [int(u) for u in args.units.split(",")]
    context = ModbusServerContext(slaves={u: AxisContext(args.ticks) for u in units}, single=False)
    server = await StartAsyncTcpServer(context=context, address=("127.0.0.1", args.port),
                                       defer_start=True, response_manipulator=respond)
    task = asyncio.create_task(server.serve_forever())
    await server.serving
    port = server.server.sockets[0].getsockname()[1]
    print(f"READY {port}", flush=True)
    await task


if __name__ == "__main__":
    # pymodbus.constants configures the root logger at import; refused requests are expected here.
    logging.getLogger().setLevel(logging.CRITICAL)
    asyncio.run(main())
