"""A python-can bus that speaks mbfc's emulated CAN bus: cannelloni v2
over UDP (what `mbfc drive-sim` serves). Written from the framing alone,
not from our Rust code:

    header  version (u8 = 2) | op code (u8, 0 = data) | seq (u8) | count (u16 BE)
    frame   can_id (u32 BE, Linux EFF/RTR/ERR flags) | len (u8) | data (none for RTR)
"""

import collections
import socket
import struct

import can

CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_ERR_FLAG = 0x20000000


class CannelloniBus(can.BusABC):
    """Binds `local` (host, port) and sends to `remote`."""

    def __init__(self, channel=None, local=("127.0.0.1", 0), remote=None, **kwargs):
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(local)
        self._remote = remote
        self._seq = 0
        self._queue = collections.deque()
        self.channel_info = f"cannelloni udp {local} -> {remote}"
        super().__init__(channel=channel or "cannelloni", **kwargs)

    def send(self, msg, timeout=None):
        can_id = msg.arbitration_id
        if msg.is_extended_id:
            can_id |= CAN_EFF_FLAG
        if msg.is_remote_frame:
            can_id |= CAN_RTR_FLAG
        frame = struct.pack(">IB", can_id, msg.dlc)
        if not msg.is_remote_frame:
            frame += bytes(msg.data)
        header = struct.pack(">BBBH", 2, 0, self._seq, 1)
        self._seq = (self._seq + 1) & 0xFF
        self._sock.sendto(header + frame, self._remote)

    def _recv_internal(self, timeout):
        if not self._queue:
            self._sock.settimeout(timeout)
            try:
                packet, _ = self._sock.recvfrom(65536)
            except socket.timeout:
                return None, False
            self._queue.extend(parse(packet))
        if not self._queue:
            return None, False
        return self._queue.popleft(), False

    def shutdown(self):
        super().shutdown()
        self._sock.close()


def parse(packet):
    """The CAN frames of one cannelloni datagram."""
    if len(packet) < 5:
        return []
    version, op, _seq, count = struct.unpack(">BBBH", packet[:5])
    if version != 2 or op != 0:
        return []
    out, pos = [], 5
    for _ in range(count):
        if pos + 5 > len(packet):
            break
        can_id, length = struct.unpack(">IB", packet[pos : pos + 5])
        pos += 5
        remote = bool(can_id & CAN_RTR_FLAG)
        n = 0 if remote else length & 0x7F
        data = packet[pos : pos + n]
        pos += n
        extended = bool(can_id & CAN_EFF_FLAG)
        out.append(
            can.Message(
                arbitration_id=can_id & (0x1FFFFFFF if extended else 0x7FF),
                is_extended_id=extended,
                is_remote_frame=remote,
                is_error_frame=bool(can_id & CAN_ERR_FLAG),
                dlc=length & 0x7F,
                data=data,
            )
        )
    return out
