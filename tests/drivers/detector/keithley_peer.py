#!/usr/bin/python3
"""An independent Keithley 6485 peer for the driver tests, written from the command lists of
/work/shared/real-devices.md section 4 (STARS m6485drv, InstrumentKit, pymeasure), not from
gonio's driver or twin. It answers on a pty, as the meter answers on RS-232.

What it knows: *IDN?, *RST, *CLS, [:]SYST:ERR?, :SYST:ZCH ON|OFF, :SYST:ZCOR ON|OFF, :SYST:ZCOR:ACQ
(needs zero check on, else error -221), :SYST:LFR 50|60, :FORM:ELEM, :SENS:CURR[:DC]:RANG <A> and
its ?, :SENS:CURR[:DC]:RANG:AUTO ON|OFF and its ?, :SENS:CURR[:DC]:NPLC 0.01..6 (60 Hz) or ..5
(50 Hz) and its ?, READ?. Headers in short or long form, with or without the leading colon.
Ranges 2 nA .. 20 mA in decades, each reading up to 2.1 of its decade; above it READ? is +9.9E37.
The range query answers the nominal 2.1e-N form. A reading takes NPLC / LFR seconds.

--elements: reply to READ? with the reading, unit suffix, a timestamp and a status field
("1.234E-3A,567,89" as InstrumentKit's test has it), whatever FORM:ELEM asked.

Usage: keithley_peer.py --current AMPS [--offset AMPS] [--elements]
Prints "PTY <path>" once the pty is open, then "CMD <line>" for every line it receives.
"""
import argparse
import os
import re
import sys
import termios
import time
import tty

IDN = "KEITHLEY INSTRUMENTS INC.,MODEL 6485,4038279,C01   Jun 23 2010 12:22:00/A02  /H"
RANGES = [2.1 * 10.0 ** e for e in range(-9, -1)]  # 2.1 nA .. 21 mA


def scpi(pattern):
    """A header pattern: an optional leading colon, the rest as written, an optional query mark."""
    return re.compile(r"^:?" + pattern + r"(\?)?$", re.IGNORECASE)


SYST_ERR = scpi(r"SYST(?:EM)?:ERR(?:OR)?(?::NEXT)?")
SYST_ZCH = scpi(r"SYST(?:EM)?:ZCH(?:ECK)?(?::STAT(?:E)?)?")
SYST_ZCOR_ACQ = scpi(r"SYST(?:EM)?:ZCOR(?:RECT)?:ACQ(?:UIRE)?")
SYST_ZCOR = scpi(r"SYST(?:EM)?:ZCOR(?:RECT)?(?::STAT(?:E)?)?")
SYST_LFR = scpi(r"SYST(?:EM)?:LFR(?:EQUENCY)?")
FORM_ELEM = scpi(r"FORM(?:AT)?:ELEM(?:ENTS)?")
CURR = r"(?:SENS(?:E)?:)?CURR(?:ENT)?(?::DC)?"
RANG_AUTO = scpi(CURR + r":RANG(?:E)?(?::UPP(?:ER)?)?:AUTO")
RANG = scpi(CURR + r":RANG(?:E)?(?::UPP(?:ER)?)?")
NPLC = scpi(CURR + r":NPLC(?:YCLES)?")
READ = scpi(r"READ")


class Meter:
    def __init__(self, current, offset, elements):
        self.current = current
        self.offset = offset
        self.elements = elements
        self.started = time.monotonic()
        self.reset()

    def reset(self):
        self.zero_check = True  # the 6485 powers up and resets with zero check on
        self.zero_correct = False
        self.zero = 0.0
        self.range = len(RANGES) - 1
        self.auto = True
        self.nplc = 6.0 if getattr(self, "lfr", 60) == 60 else 5.0
        self.lfr = getattr(self, "lfr", 60)
        self.errors = []

    def error(self, code, text):
        self.errors.append('%d,"%s"' % (code, text))

    def read(self):
        time.sleep(self.nplc / self.lfr)
        value = self.offset if self.zero_check else self.current + self.offset
        if self.zero_correct:
            value -= self.zero
        if self.auto:
            self.range = next((i for i, r in enumerate(RANGES) if abs(value) <= r), len(RANGES) - 1)
        if abs(value) > RANGES[self.range]:
            value = 9.9e37
        if self.elements:
            return "%+.6EA,%.3f,%d" % (value, time.monotonic() - self.started, 0)
        return "%+.6E" % value

    def handle(self, line):
        replies = []
        for command in line.split(";"):
            command = command.strip()
            if not command:
                continue
            head, _, arg = command.partition(" ")
            arg = arg.strip().upper()
            reply = self.one(head, arg)
            if reply is not None:
                replies.append(reply)
        return ";".join(replies) if replies else None

    def one(self, head, arg):
        def on_off():
            if arg in ("ON", "1"):
                return True
            if arg in ("OFF", "0"):
                return False
            self.error(-224, "Illegal parameter value")
            return None

        up = head.upper()
        if up == "*IDN?":
            return IDN
        if up == "*RST":
            self.reset()
            return None
        if up == "*CLS":
            self.errors = []
            return None
        m = SYST_ERR.match(head)
        if m and m.group(1):
            return self.errors.pop(0) if self.errors else '0,"No error"'
        m = SYST_ZCH.match(head)
        if m:
            if m.group(1):
                return "1" if self.zero_check else "0"
            value = on_off()
            if value is not None:
                self.zero_check = value
            return None
        if SYST_ZCOR_ACQ.match(head):
            if not self.zero_check:
                self.error(-221, "Settings conflict")
            else:
                self.zero = self.offset
            return None
        m = SYST_ZCOR.match(head)
        if m:
            if m.group(1):
                return "1" if self.zero_correct else "0"
            value = on_off()
            if value is not None:
                self.zero_correct = value
            return None
        m = SYST_LFR.match(head)
        if m:
            if m.group(1):
                return str(self.lfr)
            if arg in ("50", "60"):
                self.lfr = int(arg)
            else:
                self.error(-222, "Data out of range")
            return None
        if FORM_ELEM.match(head):
            return None  # --elements ignores it, as a meter left in another format would seem to
        m = RANG_AUTO.match(head)
        if m:
            if m.group(1):
                return "1" if self.auto else "0"
            value = on_off()
            if value is not None:
                self.auto = value
            return None
        m = RANG.match(head)
        if m:
            if m.group(1):
                return "%.6E" % RANGES[self.range]
            try:
                amps = abs(float(arg))
            except ValueError:
                self.error(-224, "Illegal parameter value")
                return None
            if amps > RANGES[-1]:
                self.error(-222, "Data out of range")
                return None
            self.range = next(i for i, r in enumerate(RANGES) if amps <= r)
            self.auto = False
            return None
        m = NPLC.match(head)
        if m:
            if m.group(1):
                return "%.2f" % self.nplc
            try:
                nplc = float(arg)
            except ValueError:
                self.error(-224, "Illegal parameter value")
                return None
            if not 0.01 <= nplc <= (6.0 if self.lfr == 60 else 5.0):
                self.error(-222, "Data out of range")
                return None
            self.nplc = nplc
            return None
        m = READ.match(head)
        if m and m.group(1):
            return self.read()
        self.error(-113, "Undefined header")
        return None


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--current", type=float, required=True)
    parser.add_argument("--offset", type=float, default=0.0)
    parser.add_argument("--elements", action="store_true")
    args = parser.parse_args()
    meter = Meter(args.current, args.offset, args.elements)
    master, slave = os.openpty()
    tty.setraw(slave)
    attrs = termios.tcgetattr(slave)
    attrs[3] &= ~termios.ECHO
    termios.tcsetattr(slave, termios.TCSANOW, attrs)
    print("PTY " + os.ttyname(slave), flush=True)
    pending = b""
    while True:
        try:
            data = os.read(master, 4096)
        except OSError:
            return  # the other side closed for good
        if not data:
            return
        pending += data
        while True:
            cut = min((i for i in (pending.find(b"\n"), pending.find(b"\r")) if i >= 0), default=-1)
            if cut < 0:
                break
            line, pending = pending[:cut].decode("ascii", "replace").strip(), pending[cut + 1:]
            if not line:
                continue
            print("CMD " + line, flush=True)
            reply = meter.handle(line)
            if reply is not None:
                os.write(master, (reply + "\n").encode("ascii"))


if __name__ == "__main__":
    sys.exit(main())
