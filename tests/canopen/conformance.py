"""The Python `canopen` package as the CANopen master against `mbfc
drive-sim` (its drives and force sensor), over cannelloni_bus.py.

    python conformance.py SCENARIO --local HOST:PORT --remote HOST:PORT --eds-dir DIR

Each scenario asserts what a real CiA 301 / CiA 402 device does and prints
one JSON object of what it measured; a failed check exits non-zero with
the reason.
"""

import argparse
import json
import os
import sys
import threading
import time

import can
import canopen
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

sys.path.insert(0, os.path.dirname(__file__))
from cannelloni_bus import CannelloniBus  # noqa: E402

DRIVE, SENSOR = 1, 16
VENDOR = 0x4D424643


def addr(s):
    host, port = s.rsplit(":", 1)
    return host, int(port)


def expect(cond, what):
    if not cond:
        raise AssertionError(what)


def abort_code(fn):
    """The SDO abort code `fn` ends with (None if it succeeds)."""
    try:
        fn()
    except SdoAbortedError as e:
        return e.code
    return None


class Bus:
    def __init__(self, args):
        self.raw = CannelloniBus(local=addr(args.local), remote=addr(args.remote))
        self.net = canopen.Network(self.raw)
        self.net.connect()
        self.eds = {
            DRIVE: os.path.join(args.eds_dir, "mbfc-virtual-drive.eds"),
            SENSOR: os.path.join(args.eds_dir, "mbfc-virtual-force-sensor.eds"),
        }
        self.frames = []
        self.lock = threading.Lock()
        self.net.notifier.add_listener(self)

    # A notifier callback: every frame, with its time.
    def __call__(self, msg):
        with self.lock:
            self.frames.append((time.monotonic(), msg))

    def node(self, node_id, cls=canopen.RemoteNode):
        n = cls(node_id, self.eds[node_id])
        self.net.add_node(n)
        n.sdo.RESPONSE_TIMEOUT = 0.5
        return n

    def seen(self, cob_id, since=0.0, remote=None):
        with self.lock:
            return [
                (t, m)
                for t, m in self.frames
                if m.arbitration_id == cob_id
                and t >= since
                and (remote is None or m.is_remote_frame == remote)
            ]

    def close(self):
        self.net.disconnect()


def mandatory(bus):
    """Every mandatory object (and the naming strings) of both devices."""
    out = {}
    for node_id, device_type, product in [(DRIVE, 0x00020192, 0x402), (SENSOR, 0x00000194, 0x404)]:
        n = bus.node(node_id)
        got = {
            "device_type": n.sdo[0x1000].raw,
            "error_register": n.sdo[0x1001].raw,
            "identity_subs": n.sdo[0x1018][0].raw,
            "vendor_id": n.sdo[0x1018][1].raw,
            "product_code": n.sdo[0x1018][2].raw,
            "revision": n.sdo[0x1018][3].raw,
            "serial": n.sdo[0x1018][4].raw,
            "device_name": n.sdo[0x1008].raw,
            "hardware_version": n.sdo[0x1009].raw,
            "software_version": n.sdo[0x100A].raw,
            "producer_heartbeat_ms": n.sdo[0x1017].raw,
        }
        expect(got["device_type"] == device_type, f"node {node_id} 0x1000: {got}")
        expect(got["identity_subs"] == 4, f"node {node_id} 0x1018:0: {got}")
        expect(got["vendor_id"] == VENDOR, f"node {node_id} vendor: {got}")
        expect(got["product_code"] == product, f"node {node_id} product: {got}")
        expect(got["serial"] == node_id, f"node {node_id} serial: {got}")
        expect(got["device_name"].startswith("mbfc virtual"), f"node {node_id} name: {got}")
        expect(got["software_version"].startswith("mbfc "), f"{got}")
        out[str(node_id)] = got
    d = bus.node(DRIVE) if DRIVE not in bus.net else bus.net[DRIVE]
    modes = d.sdo[0x6502].raw
    expect(modes == 1 << 9, f"0x6502 = {modes:#x}: cyclic synchronous torque only")
    out["supported_drive_modes"] = modes
    return out


def aborts(bus):
    """Refused SDOs carry the CiA 301 abort codes."""
    d = bus.node(DRIVE)
    cases = {
        "no object": (lambda: d.sdo.upload(0x2FFF, 0), 0x06020000),
        "no sub-index": (lambda: d.sdo.upload(0x6041, 1), 0x06090011),
        "read-only": (lambda: d.sdo.download(0x6041, 0, b"\x00\x00"), 0x06010002),
        "length": (lambda: d.sdo.download(0x6060, 0, b"\x0a\x00"), 0x06070010),
        "unsupported mode": (lambda: d.sdo.download(0x6060, 0, b"\x01"), 0x06090030),
        "mapping while valid": (lambda: d.sdo.download(0x1A00, 0, b"\x01"), 0x08000022),
        "not mappable": (
            lambda: (
                d.sdo.download(0x1800, 1, (0x80000181).to_bytes(4, "little")),
                d.sdo.download(0x1A00, 0, b"\x00"),
                d.sdo.download(0x1A00, 1, (0x60720010).to_bytes(4, "little")),
            ),
            0x06040041,
        ),
        "label too long": (lambda: d.sdo.download(0x2000, 0, b"x" * 40), 0x06070012),
    }
    out = {}
    for name, (fn, want) in cases.items():
        code = abort_code(fn)
        expect(code == want, f"{name}: abort {code!r}, expected {want:#010x}")
        out[name] = f"{code:#010x}"
    return out


def segmented(bus):
    """Strings over segmented SDO, both ways, timed."""
    d = bus.node(DRIVE)
    t0 = time.perf_counter()
    name = d.sdo.upload(0x1008, 0)
    t_up = time.perf_counter() - t0
    expect(name == b"mbfc virtual CiA 402 drive", f"0x1008: {name!r}")
    label = b"shoulder joint, left arm"
    t0 = time.perf_counter()
    d.sdo.download(0x2000, 0, label)
    t_down = time.perf_counter() - t0
    back = d.sdo.upload(0x2000, 0)
    expect(back == label, f"label read back {back!r}")
    # Force the segmented protocol for 4 bytes too.
    d.sdo.download(0x2000, 0, b"abcd", force_segment=True)
    expect(d.sdo.upload(0x2000, 0) == b"abcd", "4 bytes segmented")
    # The expedited fast path for comparison.
    t0 = time.perf_counter()
    for _ in range(20):
        d.sdo.upload(0x1000, 0)
    t_exp = (time.perf_counter() - t0) / 20
    return {
        "device_name": name.decode(),
        "upload_26_bytes_ms": round(t_up * 1e3, 2),
        "download_24_bytes_ms": round(t_down * 1e3, 2),
        "expedited_upload_ms": round(t_exp * 1e3, 2),
    }


def wait_boot_up(bus, node_id, since, timeout=1.0):
    """The boot-up message of `node_id` after `since` (canopen's own
    wait_for_bootup misses one that comes before it starts waiting)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if any(m.data[:1] == b"\x00" for _, m in bus.seen(0x700 + node_id, since)):
            return
        time.sleep(0.005)
    raise AssertionError(f"node {node_id}: no boot-up after the reset")


def wait_state(n, state, timeout=1.0):
    """The heartbeat says `state` (one already on its way may still say
    the old one)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        n.nmt.wait_for_heartbeat(timeout)
        if n.nmt.state == state:
            return
    raise AssertionError(f"node {n.id}: {n.nmt.state}, expected {state}")


def heartbeat_period(bus, node_id, seconds):
    since = time.monotonic()
    time.sleep(seconds)
    ts = [t for t, _ in bus.seen(0x700 + node_id, since)]
    gaps = [b - a for a, b in zip(ts, ts[1:])]
    return len(ts), (sum(gaps) / len(gaps) if gaps else None)


def nmt(bus):
    """NMT states as the heartbeat reports them; what each reset resets."""
    out = {}
    nodes = {DRIVE: bus.node(DRIVE), SENSOR: bus.node(SENSOR)}
    for node_id, n in nodes.items():
        n.sdo[0x1017].raw = 20
        count, period = heartbeat_period(bus, node_id, 1.0)
        expect(period is not None and 0.015 < period < 0.03, f"node {node_id}: {count} heartbeats in 1 s, every {period}; hb {n.sdo[0x1017].raw} state {n.nmt.state}")
        out[f"heartbeat_{node_id}_ms"] = round(period * 1e3, 1)
        out[f"heartbeats_{node_id}_per_s"] = count
        n.nmt.send_command(0x02)  # stop
        wait_state(n, "STOPPED")
        # A stopped node answers no SDO.
        try:
            n.sdo.upload(0x1000, 0)
            raise AssertionError(f"node {node_id} answered an SDO while stopped")
        except SdoCommunicationError:
            pass
        n.nmt.state = "OPERATIONAL"
        wait_state(n, "OPERATIONAL")
        n.nmt.state = "PRE-OPERATIONAL"
        wait_state(n, "PRE-OPERATIONAL")
    d = nodes[DRIVE]
    d.sdo[0x6060].raw = 10
    d.sdo[0x2000].raw = "kept?"
    d.sdo[0x1800][1].raw = 0x80000181
    # Reset communication: communication objects back, application kept.
    since = time.monotonic()
    d.nmt.send_command(0x82)
    wait_boot_up(bus, DRIVE, since)
    after_comm = {
        "heartbeat_ms": d.sdo[0x1017].raw,
        "tpdo1_cob_id": d.sdo[0x1800][1].raw,
        "mode": d.sdo[0x6060].raw,
        "label": d.sdo[0x2000].raw,
    }
    expect(after_comm["heartbeat_ms"] == 0, f"reset communication: {after_comm}")
    expect(after_comm["tpdo1_cob_id"] == 0x181, f"reset communication: {after_comm}")
    expect(after_comm["mode"] == 10 and after_comm["label"] == "kept?", f"{after_comm}")
    # Reset node: everything back.
    since = time.monotonic()
    d.nmt.send_command(0x81)
    wait_boot_up(bus, DRIVE, since)
    after_node = {"mode": d.sdo[0x6060].raw, "label": d.sdo[0x2000].raw}
    expect(after_node == {"mode": 0, "label": ""}, f"reset node: {after_node}")
    expect(d.sdo[0x1018][1].raw == VENDOR, "identity survives")
    out["after_reset_communication"] = after_comm
    out["after_reset_node"] = after_node
    return out


def pdo(bus):
    """Remapping with PdoMap.save(); SYNC, event-driven and RTR TPDOs."""
    d = bus.node(DRIVE)
    d.tpdo.read()
    d.rpdo.read()
    # TPDO1: statusword + position on every 2nd SYNC; TPDO2: statusword,
    # event-driven with a 50 ms event timer; TPDO3: RTR only.
    t1 = d.tpdo[1]
    t1.clear()
    t1.add_variable(0x6041)
    t1.add_variable(0x6064)
    t1.trans_type = 2
    t1.enabled = True
    t2 = d.tpdo[2]
    t2.clear()
    t2.add_variable(0x6041)
    t2.add_variable(0x6061)
    t2.trans_type = 255
    t2.event_timer = 50
    t2.inhibit_time = 100  # 10 ms
    t2.enabled = True
    t3 = d.tpdo[3]
    t3.clear()
    t3.add_variable(0x6077)
    t3.trans_type = 253
    t3.enabled = True
    t4 = d.tpdo[4]
    t4.clear()
    t4.add_variable(0x6041)
    t4.trans_type = 253
    t4.rtr_allowed = False
    t4.enabled = True
    r1 = d.rpdo[1]
    r1.clear()
    r1.add_variable(0x6040)
    r1.add_variable(0x6060)
    r1.trans_type = 255
    r1.enabled = True
    for p in (t1, t2, t3, t4, r1):
        p.save()
    # Read back what the drive now holds.
    mapped = [d.sdo[0x1A00][k].raw for k in (1, 2)]
    expect(mapped == [0x60410010, 0x60640020], f"TPDO1 mapping {mapped}")
    expect(d.sdo[0x1801][5].raw == 50 and d.sdo[0x1801][3].raw == 100, "event timer, inhibit")
    expect(d.sdo[0x1803][1].raw == 0x40000481, "RTR not allowed on TPDO4")
    d.nmt.state = "OPERATIONAL"
    # Event-driven: no SYNC at all, the event timer sends TPDO2.
    since = time.monotonic()
    time.sleep(1.0)
    event = len(bus.seen(0x281, since))
    # 20 nominal. A bound, not a timing figure (this VM stalls): a quarter
    # of nominal to twice it still fails a timer that is off, or one that
    # sends every cycle or at half its period.
    expect(5 <= event <= 40, f"{event} TPDO2 in 1 s with a 50 ms event timer")
    expect(not bus.seen(0x181, since), "TPDO1 is synchronous: none without SYNC")
    # A change is sent at once: mode 10 through RPDO1.
    since = time.monotonic()
    r1["Controlword"].raw = 0x06
    r1["Modes of operation"].raw = 10
    r1.transmit()
    time.sleep(0.1)
    t2.wait_for_reception(0.5)
    expect(t2["Modes of operation display"].raw == 10, "TPDO2 carries the new mode")
    # SYNC: TPDO1 on every second one.
    since = time.monotonic()
    for _ in range(20):
        bus.net.sync.transmit()
        time.sleep(0.01)
    # The count is exact, when the answers arrive is not: wait for the
    # tenth (at most 3 s), then 0.2 s more for any extra one.
    deadline = time.monotonic() + 3.0
    while len(bus.seen(0x181, since)) < 10 and time.monotonic() < deadline:
        time.sleep(0.02)
    time.sleep(0.2)
    sync_tpdos = len(bus.seen(0x181, since))
    expect(sync_tpdos == 10, f"{sync_tpdos} TPDO1 for 20 SYNCs with transmission type 2")
    expect(t1["Statusword"].raw & 0x6F == 0x21, f"statusword {t1['Statusword'].raw:#x}")
    # RTR: TPDO3 answers, TPDO4 (bit 30 set) does not.
    since = time.monotonic()
    bus.raw.send(can.Message(arbitration_id=0x381, is_remote_frame=True, dlc=2, is_extended_id=False))
    bus.raw.send(can.Message(arbitration_id=0x481, is_remote_frame=True, dlc=2, is_extended_id=False))
    time.sleep(0.2)
    rtr3 = len([m for _, m in bus.seen(0x381, since, remote=False)])
    rtr4 = len([m for _, m in bus.seen(0x481, since, remote=False)])
    expect(rtr3 == 1 and rtr4 == 0, f"RTR answers: TPDO3 {rtr3}, TPDO4 {rtr4}")
    d.nmt.state = "PRE-OPERATIONAL"
    return {
        "event_tpdos_per_s": event,
        "sync_tpdos_for_20_syncs": sync_tpdos,
        "rtr_answered": rtr3,
        "rtr_refused_answers": rtr4,
    }


def cia402(bus):
    """BaseNode402 drives the state machine; op_mode; EMCY; a fault
    reaction that needs no SYNC."""
    from canopen.profiles.p402 import BaseNode402

    d = BaseNode402(DRIVE, bus.eds[DRIVE])
    bus.net.add_node(d)
    d.sdo.RESPONSE_TIMEOUT = 0.5
    d.nmt.state = "PRE-OPERATIONAL"
    d.setup_402_state_machine()
    d.nmt.state = "OPERATIONAL"
    time.sleep(0.1)
    try:
        d.op_mode = "PROFILED POSITION"
        raise AssertionError("op_mode accepted a mode 0x6502 does not list")
    except TypeError:
        pass
    d.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
    expect(d.op_mode == "CYCLIC SYNCHRONOUS TORQUE", f"op_mode {d.op_mode}")
    states = []
    for target in ["READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED"]:
        d.state = target
        states.append(d.state)
    expect(states[-1] == "OPERATION ENABLED", f"{states}")
    # One SYNC starts the drive-sim's fault clock; then no SYNC at all.
    bus.net.sync.transmit()
    emcy = d.emcy.wait(0x2310, timeout=3.0)
    expect(emcy is not None, "EMCY 0x2310 decoded by canopen's consumer")
    t0 = time.monotonic()
    while d.state != "FAULT" and time.monotonic() - t0 < 1.0:
        d.check_statusword()
        time.sleep(0.01)
    expect(d.state == "FAULT", f"fault reaction ended without SYNC: {d.state}")
    expect(d.sdo[0x1001].raw & 0x03 == 0x03, "error register: generic + current")
    # Fault reset (0x80): switch on disabled, EMCY "error reset", error gone.
    d.controlword = 0x80
    t0 = time.monotonic()
    while d.state != "SWITCH ON DISABLED" and time.monotonic() - t0 < 1.0:
        time.sleep(0.01)
    time.sleep(0.1)
    reset = [e for e in d.emcy.log if e.code == 0x0000]
    expect(reset and not d.emcy.active, f"reset EMCY: log {d.emcy.log}, active {d.emcy.active}")
    return {
        "states": states,
        "emcy": {"code": f"{emcy.code:#06x}", "register": f"{emcy.register:#04x}", "text": emcy.get_desc()},
        "after_reset": d.state,
    }


def eds_values(bus):
    """Every object the EDS lists uploads, with its type's size and the
    EDS's default value."""
    out = {}
    for node_id in (DRIVE, SENSOR):
        n = bus.node(node_id)
        checked = 0
        for index in n.object_dictionary:
            obj = n.object_dictionary[index]
            entries = obj.values() if hasattr(obj, "values") else [obj]
            for var in entries:
                raw = n.sdo.upload(var.index, var.subindex)
                size = {1: 1, 2: 1, 3: 2, 4: 4, 5: 1, 6: 2, 7: 4}.get(var.data_type)
                where = f"node {node_id} {var.index:#06x}:{var.subindex}"
                if size is not None:
                    expect(len(raw) == size, f"{where}: {len(raw)} bytes, type {var.data_type:#x}")
                if var.default is not None:
                    value = var.decode_raw(raw)
                    expect(value == var.default, f"{where} ({var.name}): {value!r} != {var.default!r}")
                checked += 1
        out[str(node_id)] = checked
    return out


SCENARIOS = {f.__name__: f for f in [mandatory, aborts, segmented, nmt, pdo, cia402, eds_values]}


def main():
    p = argparse.ArgumentParser()
    p.add_argument("scenario", choices=sorted(SCENARIOS))
    p.add_argument("--local", required=True)
    p.add_argument("--remote", required=True)
    p.add_argument("--eds-dir", required=True)
    p.add_argument("--drive", type=int, default=1, help="the drive's node id (1 of the planar arm, 1-7 of the Panda)")
    a = p.parse_args()
    global DRIVE
    DRIVE = a.drive
    bus = Bus(a)
    try:
        print(json.dumps(SCENARIOS[a.scenario](bus)))
    finally:
        bus.close()


if __name__ == "__main__":
    main()
