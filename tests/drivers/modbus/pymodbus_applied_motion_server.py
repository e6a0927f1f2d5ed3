#!/usr/bin/python3
"""An independent Modbus TCP peer for the Applied Motion strategy: pymodbus (3.0.x) playing an
Applied Motion / MOONS' ST-series drive, written from the tables of ../shared/real-devices.md
section 1 (the vendor's manual 920-0176 Rev A), NOT from profiles/applied-motion.toml or the C++
headers: if the profile or the strategy has an address, bit or opcode wrong, this peer disagrees.

What it plays (holding registers, 0-based wire address = 4xxxx - 40001, high word first = SCL PR 5):
  40001 alarm code, 40002 status code, 40007-08 immediate absolute position (counts),
  40028 AC, 40029 DE (1/6 rev/s^2), 40030 VE (1/240 rev/s), 40031-32 DI, 40053 steps/rev / 2,
  40125 command opcode, 40126-40130 its parameters.
  Opcodes: FP 0x67 absolute move to DI, FL 0x66 relative, SH 0x6E seek home, FH 0xDB find home,
  SK 0xE1 stop, SKD 0xE2 stop with DE, ME 0x9F, MD 0x9E, AX 0xBA alarm reset.
  Status bits: 0 enabled, 2 fault, 3 in position, 4 moving, 6 stopping, 9 alarm, 10 homing.
  Alarm bits: 0 position error limit, 1 CCW limit, 2 CW limit, 3 over temperature, 7 over-current.
  Function codes 03, 06, 16 only; at most 50 registers a request (exception 03 beyond).
Dynamics: a move or homing completes after --ticks status reads and jumps to its end point.
The drive powers up disabled (ME enables it). --alarm-on-move N:BIT raises alarm BIT (and the
fault bit, motor disabled) instead of finishing the N-th FP move.

Every opcode written is printed as "OPCODE <unit> 0x<code> <param words>" on stdout, so a test
can check the sequence the strategy sent.

Usage: pymodbus_applied_motion_server.py [--port P] [--units 1] [--ticks N] [--steps-per-rev S]
                                         [--alarm-on-move N:BIT]
Prints "READY <port>" on stdout once it listens (port 0: the kernel picks one).
"""
import argparse
import asyncio
import logging

from pymodbus.datastore import ModbusServerContext, ModbusSlaveContext
from pymodbus.pdu import ExceptionResponse
from pymodbus.server.async_io import StartAsyncTcpServer

ALARM, STATUS, POSITION, AC, DE, VE, DI = 0, 1, 6, 27, 28, 29, 30
STEPS_HALF, OPCODE, PARAMS = 52, 124, 125
# Registers the drive has (the manual's 40001-40053 block and the opcode block), of which these
# may be written.
VALID = set(range(0, 53)) | set(range(124, 130))
WRITABLE = {AC, DE, VE, DI, DI + 1, OPCODE} | set(range(125, 130))
FP, FL, SH, FH, SK, SKD, ME, MD, AX = 0x67, 0x66, 0x6E, 0xDB, 0xE1, 0xE2, 0x9F, 0x9E, 0xBA
ENABLED, FAULT, IN_POSITION, MOVING, STOPPING, ALARM_BIT, HOMING = 1, 4, 8, 16, 64, 512, 1024
MAX_REGISTERS = 50

pending_exception = []


def to_i32(high, low):
    value = (high << 16) | low
    return value - (1 << 32) if value & 0x80000000 else value


def from_i32(value):
    value &= 0xFFFFFFFF
    return [value >> 16, value & 0xFFFF]


class DriveContext(ModbusSlaveContext):
    def __init__(self, unit, ticks, steps_per_rev, alarm_on_move):
        super().__init__(zero_mode=True)
        self.unit = unit
        self.regs = {a: 0 for a in VALID}
        self.regs[STEPS_HALF] = steps_per_rev // 2
        self.regs[AC], self.regs[DE], self.regs[VE] = 600, 600, 2400  # 100 rev/s^2, 10 rev/s
        self.ticks = ticks
        self.left = 0
        self.target = 0
        self.homing = False
        self.enabled = False
        self.alarm_on_move = alarm_on_move
        self.moves = 0

    def validate(self, fc_as_hex, address, count=1):
        span = range(address, address + count)
        if count > MAX_REGISTERS:
            pending_exception.append(3)
            return True  # answered with the pending exception by respond()
        if fc_as_hex == 3:
            return all(a in VALID for a in span)
        if fc_as_hex in (6, 16):
            return all(a in VALID for a in span)
        return False

    def _status(self):
        status = self.regs[STATUS] & (MOVING | HOMING | IN_POSITION | STOPPING)
        if self.enabled:
            status |= ENABLED
        if self.regs[ALARM]:
            status |= ALARM_BIT
        if self.regs[ALARM] & ~0b110:  # anything but the limits faults the drive
            status |= FAULT
        return status

    def _tick(self):
        status = self.regs[STATUS]
        if status & MOVING:
            self.left -= 1
            if self.left <= 0:
                end = 0 if self.homing else self.target
                self.regs[POSITION], self.regs[POSITION + 1] = from_i32(end)
                status = (status & ~(MOVING | HOMING | STOPPING)) | IN_POSITION
                if self.pending_alarm is not None:
                    status &= ~IN_POSITION
                    self.regs[ALARM] |= 1 << self.pending_alarm
                    self.enabled = False
                    self.pending_alarm = None
                self.homing = False
        self.regs[STATUS] = status
        self.regs[STATUS] = self._status()

    pending_alarm = None

    def getValues(self, fc_as_hex, address, count=1):
        if address <= STATUS < address + count:
            self._tick()
        return [self.regs[a] for a in range(address, address + count)]

    def _start(self, target, homing):
        if not self.enabled or self.regs[ALARM]:
            self.regs[ALARM] |= 1 << 12  # commanded to run while disabled
            return
        self.target = target
        self.homing = homing
        self.left = self.ticks
        self.regs[STATUS] = (self.regs[STATUS] | MOVING | (HOMING if homing else 0)) & ~IN_POSITION

    def _opcode(self, code):
        params = [self.regs[a] for a in range(125, 130)]
        print(f"OPCODE {self.unit} 0x{code:02X} {' '.join(str(p) for p in params)}", flush=True)
        position = to_i32(self.regs[POSITION], self.regs[POSITION + 1])
        distance = to_i32(self.regs[DI], self.regs[DI + 1])
        if code == FP:
            self.moves += 1
            if self.alarm_on_move and self.alarm_on_move[0] == self.moves:
                self.pending_alarm = self.alarm_on_move[1]
            self._start(distance, False)
        elif code == FL:
            self._start(position + distance, False)
        elif code in (SH, FH):
            self._start(0, True)
        elif code in (SK, SKD):
            self.homing = False
            self.regs[STATUS] &= ~(MOVING | HOMING)
        elif code == ME:
            if not self.regs[ALARM] & ~0b110:
                self.enabled = True
        elif code == MD:
            self.enabled = False
        elif code == AX:
            self.regs[ALARM] = 0
        else:
            pending_exception.append(3)
            return
        self.regs[STATUS] = self._status()

    def setValues(self, fc_as_hex, address, values):
        span = range(address, address + len(values))
        if any(a not in WRITABLE for a in span):
            pending_exception.append(0x12)  # not writable
            return
        for offset, value in enumerate(values):
            self.regs[address + offset] = value
        if OPCODE in span:
            self._opcode(self.regs[OPCODE])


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
    parser.add_argument("--units", default="1")
    parser.add_argument("--ticks", type=int, default=2)
    parser.add_argument("--steps-per-rev", type=int, default=20000)
    parser.add_argument("--alarm-on-move", default="")
    args = parser.parse_args()
    alarm = tuple(int(x) for x in args.alarm_on_move.split(":")) if args.alarm_on_move else None
    units = [int(u) for u in args.units.split(",")]
    slaves = {u: DriveContext(u, args.ticks, args.steps_per_rev, alarm) for u in units}
    context = ModbusServerContext(slaves=slaves, single=False)
    server = await StartAsyncTcpServer(context=context, address=("127.0.0.1", args.port),
                                       defer_start=True, response_manipulator=respond)
    task = asyncio.create_task(server.serve_forever())
    await server.serving
    port = server.server.sockets[0].getsockname()[1]
    print(f"READY {port}", flush=True)
    await task


if __name__ == "__main__":
    logging.getLogger().setLevel(logging.CRITICAL)
    asyncio.run(main())
