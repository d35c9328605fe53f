"""A vehicle-side lidarseg client in Python: publishes one scan and prints its labels.

    pip install iceoryx2==0.10.0
    lidarseg serve --bundle configs/bundles/synth-base &      # the runtime
    python runtime/examples/python/client.py [PREFIX]

The types mirror runtime/src/ipc/wire.rs field for field, with the same iceoryx2 type names;
iceoryx2 refuses to connect if a name, size or alignment differs.
"""

import ctypes
import math
import sys
import time

import iceoryx2 as iox2


class Point(ctypes.Structure):
    _fields_ = [("x", ctypes.c_float), ("y", ctypes.c_float), ("z", ctypes.c_float),
                ("remission", ctypes.c_float)]

    @staticmethod
    def type_name() -> str:
        return "lidarseg::Point"


class ScanHeader(ctypes.Structure):
    _fields_ = [("sequence", ctypes.c_uint64), ("timestamp_ns", ctypes.c_uint64),
                ("point_count", ctypes.c_uint32), ("sensor_id", ctypes.c_uint32)]

    @staticmethod
    def type_name() -> str:
        return "lidarseg::ScanHeader"


class LabelsHeader(ctypes.Structure):
    _fields_ = [("sequence", ctypes.c_uint64), ("timestamp_ns", ctypes.c_uint64),
                ("age_ns", ctypes.c_uint64), ("bundle_version", ctypes.c_uint32),
                ("point_count", ctypes.c_uint32), ("flags", ctypes.c_uint32),
                ("dropped_before", ctypes.c_uint32), ("stage_ns", ctypes.c_uint32 * 7),
                ("error", ctypes.c_uint32),
                ("bundle_id", ctypes.c_uint8 * 32)]

    @staticmethod
    def type_name() -> str:
        return "lidarseg::LabelsHeader"


def main() -> None:
    prefix = sys.argv[1] if len(sys.argv) > 1 else "lidarseg"
    node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)

    def pubsub(name, payload, header, buffer):
        return (node.service_builder(iox2.ServiceName.new(f"{prefix}/{name}"))
                .publish_subscribe(payload).user_header(header)
                .max_publishers(1).subscriber_max_buffer_size(buffer)
                .history_size(0).enable_safe_overflow(True).open_or_create())

    def event(name):
        return node.service_builder(iox2.ServiceName.new(f"{prefix}/{name}")).event().open_or_create()

    scans = pubsub("scans", iox2.Slice[Point], ScanHeader, 1)
    labels = pubsub("labels", iox2.Slice[ctypes.c_uint8], LabelsHeader, 2)
    publisher = scans.publisher_builder().initial_max_slice_len(150000).create()
    notifier = event("scans/event").notifier_builder().create()
    subscriber = labels.subscriber_builder().buffer_size(2).create()
    listener = event("labels/event").listener_builder().create()

    n = 20000
    sample = publisher.loan_slice_uninit(n)
    h = sample.user_header().contents
    h.sequence, h.timestamp_ns, h.point_count, h.sensor_id = 1, time.time_ns(), n, 0
    points = (Point * n).from_address(sample.payload().as_ptr())
    for i in range(n):
        a, e, r = i * 0.000314, math.radians(-24 + 26 * ((i * 7) % n) / n), 5 + (i % 50)
        points[i] = Point(r * math.cos(e) * math.cos(a), r * math.cos(e) * math.sin(a),
                          r * math.sin(e), 0.3)
    sample.assume_init().send()
    notifier.notify()

    deadline = time.time() + 20
    while time.time() < deadline:
        listener.timed_wait(iox2.Duration.from_millis(200))
        got = subscriber.receive()
        if got is None:
            continue
        header = got.user_header().contents
        ids = bytes((ctypes.c_uint8 * header.point_count).from_address(got.payload().as_ptr()))
        counts = {}
        for label in ids:
            counts[label] = counts.get(label, 0) + 1
        print(f"scan {header.sequence}: {header.point_count} labels, flags {header.flags}, "
              f"bundle version {header.bundle_version}, total {header.stage_ns[6] / 1e6:.1f} ms")
        print("train id -> points:", dict(sorted(counts.items())))
        return
    sys.exit("no labels within 20 s: is `lidarseg serve` running on this prefix?")


if __name__ == "__main__":
    main()
