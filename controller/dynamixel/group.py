"""Group access of the Dynamixel bus driver: Sync Write, (Fast) Sync Read with per-servo error
bytes and retries, Bulk Read, and multi-item feedback (contiguous or through the indirect
addresses). GroupAccess is a base of controller.dynamixel.DynamixelBus and relies on its port,
packet handler, caches, counters and transfer helpers."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Mapping, Sequence

from dynamixel_sdk import GroupBulkRead, GroupSyncRead, GroupSyncWrite
from dynamixel_sdk import robotis_def as D

from controller.dynamixel.errors import ALERT_BIT, BusError
from controller.dynamixel.packets import BROADCAST_ID, needs_stuffing
from controller.dynamixel.control_table import Item, decode_value, encode_value

__all__ = ["GroupAccess", "FeedbackBlock", "FEEDBACK_ITEMS", "FAST_READ_FIRMWARE"]

FAST_READ_FIRMWARE = 45          # X-series firmware that first answers Fast Sync Read (assumed)
FEEDBACK_ITEMS = ("Present Position", "Present Velocity", "Present Current", "Hardware Error Status")


@dataclass(frozen=True)
class FeedbackBlock:
    """A multi-item read: ``address``/``length`` on the bus, item -> (offset, Item) inside."""

    address: int
    length: int
    layout: tuple[tuple[str, int, Item], ...]


class GroupAccess:
    """The group reads and writes of DynamixelBus (see there)."""

    # ---- group access -------------------------------------------------------------------------
    def sync_write(self, item: str, values: Mapping[int, int]) -> None:
        """One Sync Write of raw ``values`` {id: value} to ``item`` (no status packets)."""
        self._check_open()
        ids = tuple(values.keys())
        key = (item, ids)
        it = self._plans.get(key)
        if it is None:               # first use of this (item, ids): validate once, then cache
            self._check_ids(ids)
            it = self._common_item(ids, item)
            self._plans[key] = it
        encoded = [encode_value(it, values[i]) for i in ids]
        params = bytearray()
        for i, data in zip(ids, encoded):
            params += bytes([i]) + data
        head = bytes([it.address & 0xFF, it.address >> 8, it.size & 0xFF, it.size >> 8])
        if needs_stuffing(D.INST_SYNC_WRITE, head + params):
            result, _, _ = self._txrx_stuffed(BROADCAST_ID, D.INST_SYNC_WRITE, head + bytes(params), False)
        else:
            key = (it.address, it.size)
            writer, last_ids = self._writers.get(key, (None, ()))
            if writer is None or last_ids != ids:
                writer = GroupSyncWrite(self._port, self._ph, it.address, it.size)
                for i, data in zip(ids, encoded):
                    writer.addParam(i, list(data))
                self._writers[key] = (writer, ids)
            else:
                for i, data in zip(ids, encoded):
                    writer.changeParam(i, list(data))
            result = writer.txPacket()
        self.counters.transfers += 1
        if result != D.COMM_SUCCESS:
            raise self._comm_error(None, result, f"sync write {item}")

    def _reader(self, address: int, length: int, ids: tuple[int, ...]) -> GroupSyncRead:
        key = (address, length, ids)
        reader = self._readers.get(key)
        if reader is None:
            reader = GroupSyncRead(self._port, self._ph, address, length)
            for i in ids:
                reader.addParam(i)
            self._readers[key] = reader
        return reader

    def _plain_sync_read(self, address: int, length: int, ids: tuple[int, ...], what: str
                         ) -> dict[int, tuple[int, bytes]]:
        """{id: (error byte, data)} by Sync Read, retrying the servos that did not answer."""
        return self._read_with_retries(
            ids, {i: length for i in ids}, what,
            lambda pending: self._reader(address, length, pending).txPacket())

    def _read_with_retries(self, ids: tuple[int, ...], lengths: dict[int, int], what: str, send
                           ) -> dict[int, tuple[int, bytes]]:
        got: dict[int, tuple[int, bytes]] = {}
        pending = ids
        failure: BusError | None = None
        for k in range(1 + self.retries):
            if k:
                self.counters.retries += 1
            self.counters.transfers += 1
            result = send(pending)
            if result != D.COMM_SUCCESS:
                raise self._comm_error(None, result, what)
            waiting = set(pending)
            resend = set()           # servos that got our packet corrupt (error 3): asked again
            malformed = None         # the servo whose reply was malformed (it, not the last one waited for)
            # Take status packets in whatever order they come, by id: the SDK's readRx would
            # throw away the next servo's reply while waiting for a missing one.
            while waiting:
                rx, result = self._ph.rxPacket(self._port, False)
                if result != D.COMM_SUCCESS:
                    break
                i = rx[4]
                if i not in waiting:
                    continue
                n_params = (rx[5] | rx[6] << 8) - 4
                if rx[8] & 0x7F == 3 and k < self.retries:      # our packet arrived corrupt: resend
                    self.counters.servo_errors += 1
                    resend.add(i)
                    waiting.discard(i)
                elif rx[8] & 0x7F or n_params == lengths[i]:
                    got[i] = (rx[8], bytes(rx[9: 9 + lengths[i]]))
                    waiting.discard(i)
                else:
                    result, malformed = D.COMM_RX_CORRUPT, i
                    break
            self._port.is_using = False
            failed = {i: self._comm_error(i, result if result != D.COMM_SUCCESS else D.COMM_RX_CORRUPT, what)
                      for i in pending if i in waiting}
            if failed:
                failure = failed.get(malformed, next(iter(failed.values())))
            if not waiting and not resend:
                return got
            pending = tuple(i for i in pending if i in waiting or i in resend)
        raise failure

    def _fast_sync_read(self, address: int, length: int, ids: tuple[int, ...], what: str
                        ) -> dict[int, tuple[int, bytes]] | None:
        """{id: (error, data)} by one Fast Sync Read, or None if the reply failed (counted)."""
        self.counters.transfers += 1
        result = self._reader(address, length, ids).fastSyncReadTxPacket()
        if result != D.COMM_SUCCESS:
            raise self._comm_error(None, result, what)
        rx, result = self._ph.rxPacket(self._port, True)
        if result != D.COMM_SUCCESS:
            self._comm_error(ids[0] if len(ids) == 1 else None, result, what)
            return None
        # Fast replies are not byte-stuffed (e-manual, Protocol 2.0, Fast Sync Read): FF FF FD FD
        # in the data is data.
        body = bytes(rx[8:-2])
        out: dict[int, tuple[int, bytes]] = {}
        pos = 0
        for k, i in enumerate(ids):
            if pos + 2 + length > len(body) or body[pos + 1] != i:
                self.counters.crc_errors += 1
                return None
            out[i] = (body[pos], body[pos + 2: pos + 2 + length])
            pos += 2 + length + (2 if k < len(ids) - 1 else 0)
        return out

    def _group_read(self, address: int, length: int, ids: tuple[int, ...], fast: bool, what: str
                    ) -> dict[int, tuple[int, bytes]]:
        self._check_open()
        if not fast:
            return self._plain_sync_read(address, length, ids, what)
        split = self._fast_split.get(ids)
        if split is None:
            capable = tuple(i for i in ids if self.info(i).firmware >= FAST_READ_FIRMWARE)
            split = self._fast_split[ids] = (capable, tuple(i for i in ids if i not in capable))
        capable, rest = split
        got: dict[int, tuple[int, bytes]] = {}
        if capable:
            fast_got = self._fast_sync_read(address, length, capable, what)
            if fast_got is None:
                self.counters.fast_read_fallbacks += 1
                rest = ids
            else:
                got.update(fast_got)
        if rest:
            got.update(self._plain_sync_read(address, length, rest, what))
        return got

    def _decode_group(self, raw: dict[int, tuple[int, bytes]], decode, what: str,
                      allow_alert: bool, hardware=None):
        values = {}
        bad: list[tuple[int, int]] = []
        for i, (error, data) in raw.items():
            if error & 0x7F:
                bad.append((i, error))
                continue
            values[i] = decode(i, data)
            if error & ALERT_BIT and not allow_alert:
                bad.append((i, error))
        if bad:
            i, error = bad[0]
            hw = hardware(values[i]) if (hardware is not None and i in values) else None
            raise self._servo_error(i, error, what, values=values, hardware=hw)
        return values

    def sync_read(self, item: str, ids: Iterable[int], *, allow_alert: bool = False) -> dict[int, int]:
        """{id: raw value} of ``item`` by one Sync Read (each servo's error byte checked)."""
        return self._read_item(item, ids, False, allow_alert)

    def fast_sync_read(self, item: str, ids: Iterable[int], *, allow_alert: bool = False) -> dict[int, int]:
        """{id: raw value} of ``item`` by Fast Sync Read, falling back to Sync Read for servos
        whose firmware lacks it or when the fast reply fails."""
        return self._read_item(item, ids, True, allow_alert)

    def _read_item(self, item: str, ids, fast: bool, allow_alert: bool) -> dict[int, int]:
        ids = tuple(ids)
        key = (item, ids, fast)
        plan = self._plans.get(key)
        if plan is None:             # first use of this (item, ids): validate once, then cache
            self._check_ids(ids)
            plan = (self._common_item(ids, item), f"{'fast ' if fast else ''}sync read {item}")
            self._plans[key] = plan
        it, what = plan
        raw = self._group_read(it.address, it.size, ids, fast, what)
        size, signed = it.size, it.signed
        values = {}
        for i, (error, data) in raw.items():
            if error:                # error number or Alert: the careful path names it
                return self._decode_group(raw, lambda i, data: decode_value(it, data), what, allow_alert)
            values[i] = int.from_bytes(data[:size], "little", signed=signed)
        return values

    def bulk_read(self, requests: Mapping[int, str], *, allow_alert: bool = False) -> dict[int, int]:
        """{id: raw value} of a different item per servo, by one Bulk Read."""
        self._check_open()
        ids = self._check_ids(requests.keys())
        items = {i: self._item(i, requests[i]) for i in ids}
        def send(pending):
            reader = GroupBulkRead(self._port, self._ph)
            for i in pending:
                reader.addParam(i, items[i].address, items[i].size)
            return reader.txPacket()

        raw = self._read_with_retries(ids, {i: items[i].size for i in ids}, "bulk read", send)
        return self._decode_group(raw, lambda i, data: decode_value(items[i], data), "bulk read", allow_alert)

    # ---- multi-item feedback ------------------------------------------------------------------
    def configure_feedback(self, ids: Iterable[int], items: Sequence[str] = FEEDBACK_ITEMS) -> None:
        """Make ``items`` readable in one group read: directly if they are contiguous in the
        control table, else through Indirect Address 1.. -> Indirect Data 1.. on each servo."""
        ids = self._check_ids(ids)
        items = tuple(items)
        if len(set(items)) != len(items) or not items:
            raise ValueError(f"configure_feedback: items must be distinct and non-empty, got {items}")
        for i in ids:
            model = self.model(i)
            its = [model.item(n) for n in items]
            ordered = sorted(its, key=lambda it: it.address)
            contiguous = all(a.address + a.size == b.address for a, b in zip(ordered, ordered[1:]))
            if contiguous:
                start = ordered[0].address
                layout = tuple((it.name, it.address - start, it) for it in its)
                self._feedback[i] = FeedbackBlock(start, sum(it.size for it in its), layout)
                continue
            addr_item, data_item = model.item("Indirect Address 1"), model.item("Indirect Data 1")
            slots = (data_item.address - addr_item.address) // 2
            targets = [it.address + k for it in its for k in range(it.size)]
            if len(targets) > slots:
                raise ValueError(f"servo {i}: {len(targets)} bytes of feedback exceed {slots} indirect slots")
            payload = b"".join(t.to_bytes(2, "little") for t in targets)
            self._write_bytes(i, addr_item.address, payload, "Indirect Address 1..")
            layout, offset = [], 0
            for it in its:
                layout.append((it.name, offset, it))
                offset += it.size
            self._feedback[i] = FeedbackBlock(data_item.address, offset, tuple(layout))
        blocks = {(self._feedback[i].address, self._feedback[i].length, self._feedback[i].layout) for i in ids}
        if len(blocks) != 1:
            raise ValueError(f"configure_feedback: servos {list(ids)} need different layouts; "
                             "configure them separately")

    def read_feedback(self, ids: Iterable[int], *, fast: bool = True, allow_alert: bool = False
                      ) -> dict[int, dict[str, int]]:
        """{id: {item: raw value}} of the configured feedback items, in one (fast) sync read.
        A hardware error raises ServoError with the decoded bits and ``values`` the full result."""
        ids = self._check_ids(ids)
        missing = [i for i in ids if i not in self._feedback]
        if missing:
            raise ValueError(f"read_feedback: call configure_feedback for servos {missing} first")
        block = self._feedback[ids[0]]
        if any(self._feedback[i] != block for i in ids):
            raise ValueError(f"read_feedback: servos {list(ids)} have different feedback layouts")
        what = f"{'fast ' if fast else ''}feedback read"
        raw = self._group_read(block.address, block.length, ids, fast, what)

        def decode(i, data):
            return {name: decode_value(it, data[off: off + it.size]) for name, off, it in block.layout}

        hardware = (lambda v: v.get("Hardware Error Status")) if any(
            n == "Hardware Error Status" for n, _, _ in block.layout) else None
        values = self._decode_group(raw, decode, what, allow_alert, hardware)
        if not allow_alert and hardware is not None:
            for i, v in values.items():
                if v["Hardware Error Status"]:
                    raise self._servo_error(i, ALERT_BIT, what, values=values,
                                            hardware=v["Hardware Error Status"])
        return values
