"""O3D201 driver throughput against the fake on loopback: trigger+grab latency and parser speed.

    python bench/o3d201_grab.py [--frames 300]

Prints figures; never a test (timing depends on the machine's load).
"""

from __future__ import annotations

import argparse
import statistics
import time

from drivers.o3d201 import O3D201Camera
from drivers.o3d201 import protocol as p
from drivers.o3d201.fake import FakeO3D201
from drivers.o3d201.synthetic import PlaneBoxScene


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=300)
    args = ap.parse_args()
    scene = PlaneBoxScene()
    frames = {i: scene(i) for i in range(8)}  # pre-rendered: measure the driver, not the scene
    with FakeO3D201(source=lambda i: frames[i % 8]) as fake:
        with O3D201Camera("127.0.0.1", fake.xmlrpc_port, fake.data_port, heartbeat_s=0) as cam:
            cam.configure(trigger_mode="software")
            cam.arm()
            lat = []
            t0 = time.perf_counter()
            for _ in range(args.frames):
                t = time.perf_counter()
                cam.trigger()
                cam.grab(2.0)
                lat.append((time.perf_counter() - t) * 1e3)
            total = time.perf_counter() - t0
    lat.sort()
    print(f"trigger+grab over loopback: {args.frames / total:.0f} frames/s, latency median "
          f"{statistics.median(lat):.2f} ms, p99 {lat[int(0.99 * len(lat)) - 1]:.2f} ms")
    block = p.encode_image(p.Header(), frames[0][0])
    stream = block * 200
    t = time.perf_counter()
    parser = p.ImageStreamParser()
    for i in range(0, len(stream), 1448):  # TCP-segment-sized chunks
        parser.feed(stream[i:i + 1448])
    dt = time.perf_counter() - t
    print(f"stream parser, 1448-byte chunks: {200 / dt:.0f} images/s ({len(stream) / dt / 1e6:.0f} MB/s)")


if __name__ == "__main__":
    main()
