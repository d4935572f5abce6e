"""zenoh camera-frame benchmark: bytes path vs shared memory, two processes, ping-pong.

Run from the repository root:

    .venv/bin/python benchmarks/bench_zenoh.py [--frames N] [--rounds R] [--variants a,b,...]

For each variant a publisher process (listening on a free ``tcp/127.0.0.1`` port, blocking
congestion control, express, like the plant) sends 640x480 mono8 frames in the wire layout of
``flightcore.wire`` (plus the 96-byte target sample after each frame, as the plant does), and a
subscriber process reads them with ``companion.camera_sources.ZenohSource`` (the companion's code)
and answers each frame with a small UDP datagram (like the companion's setpoint). The publisher
sends the next frame when the answer is in, at most one frame per ``--min-interval-ms``.

Reported per frame (medians over the rounds of each round's statistic):

* put: publisher wall time to build the payload and return from ``put`` [us] (median, p90);
* callback: ``put`` start -> the subscriber's sample callback stamped it (``Frame.received_s``) [us] (median);
* one-way: ``put`` start -> ``ZenohSource.read`` returned the frame in the subscriber [us]
  (CLOCK_MONOTONIC is shared by processes on one host) (median, p99);
* rtt: ``put`` start -> the UDP answer received by the publisher [us] (median, p99);
* cpu pub / cpu sub: process CPU time (user + system, all threads incl. zenoh's, getrusage)
  per frame over the measured frames [us];
* lost: frames without an answer within 2 s; shm at sub: frames the subscriber received in
  shared memory (``ZenohSource.shm_frames``, warm-up included).

Variants:

* ``tcp``: the legacy payload (``header + image.tobytes()``), SHM disabled in both sessions;
* ``bytes``: the legacy payload, zenoh's default config (SHM on: zenoh itself copies puts larger
  than ``transport/shared_memory/transport_optimization/message_size_threshold`` into its own SHM
  pool when the peer is on the same host);
* ``join``: a single-copy payload (``b"".join((header, image.data))``, today's pack_frame), default config;
* ``shm``: an explicit ``zenoh.shm.ShmProvider`` buffer per frame, header and pixels written into it;
* ``shm-suboff``: as ``shm`` with SHM disabled in the subscriber (zenoh falls back to the network);
* ``plant`` / ``plant-noshm``: ``flightcore.frame_bus.FramePublisher`` as the plant uses it
  (default / ``shm=False``).

A script, not a test: the numbers depend on the machine and its load; compare them as ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import socket
import statistics
import struct
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from flightcore import wire  # noqa: E402

WIDTH, HEIGHT = 640, 480
REPLY = struct.Struct("<Idd")          # seq, received_s, ready_s (CLOCK_MONOTONIC, subscriber)
VARIANTS = ("tcp", "bytes", "join", "shm", "shm-suboff", "plant", "plant-noshm")
SUB_SHM_OFF = {"tcp", "shm-suboff"}
PUB_SHM_OFF = {"tcp"}


def free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def session_config(listen: str | None, connect: str | None, shm: bool):
    cfg = wire.zenoh_peer_config(listen=listen, connect=connect)
    if not shm:
        cfg.insert_json5("transport/shared_memory/enabled", "false")
    return cfg


def cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def legacy_pack(header: wire.FrameHeader, image: np.ndarray) -> bytes:
    """The payload as pack_frame built it before: header + image.tobytes() (two 307 KB copies)."""
    return wire.pack_frame_header(header) + image.tobytes()


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q))


# ------------------------------------------------------------------------------------------
# roles


def run_sub(args: argparse.Namespace) -> int:
    import zenoh

    from companion.camera_sources import ZenohSource
    from flightcore.errors import CameraError

    session = zenoh.open(session_config(None, args.connect, args.shm))
    src = ZenohSource(wire.camera_key(), connect=args.connect, session=session)
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    total = args.warmup + args.frames
    cpu0 = None
    n = 0
    try:
        while n < total:
            try:
                frame = src.read(5.0)
            except CameraError:   # frames lost: report what came
                break
            ready = time.monotonic()
            if frame.seq == args.warmup:
                cpu0 = cpu_s()
            udp.sendto(REPLY.pack(frame.seq, frame.received_s, ready), ("127.0.0.1", args.udp_port))
            n += 1
        cpu1 = cpu_s()
    finally:
        src.close()
        session.close()
    print(json.dumps({"cpu_s": cpu1 - (cpu0 if cpu0 is not None else cpu1), "frames": n,
                      "rejected": src.rejected, "dropped": src.dropped, "shm_frames": src.shm_frames}))
    return 0


def _publisher(variant: str, listen: str, shm_frames: int):
    """(put_frame(header, image), put_target(bytes), matching() -> bool, close()) for a variant."""
    import zenoh

    if variant.startswith("plant"):
        from flightcore.frame_bus import FramePublisher

        kwargs = {"shm": False} if variant == "plant-noshm" else {"shm_capacity_frames": shm_frames}
        fp = FramePublisher(listen, blocking=True, **kwargs)
        return (fp.publish_frame, lambda stamp: fp.publish_target(stamp, (0.0,) * 11),
                lambda: fp.matching, fp.close)

    session = zenoh.open(session_config(listen, None, variant not in PUB_SHM_OFF))
    cc = zenoh.CongestionControl.BLOCK
    cam = session.declare_publisher(wire.camera_key(), congestion_control=cc, express=True)
    tgt = session.declare_publisher(wire.target_key(), congestion_control=cc, express=True)
    size = wire.FRAME_HEADER_SIZE + WIDTH * HEIGHT
    if variant in ("tcp", "bytes"):
        def put_frame(h, img):
            cam.put(legacy_pack(h, img))
    elif variant == "join":
        def put_frame(h, img):
            cam.put(wire.pack_frame(h, img))
    else:
        from zenoh import shm

        provider = shm.ShmProvider.default_backend((shm_frames + 1) * size)
        policy = shm.BlockOn(shm.GarbageCollect())

        def put_frame(h, img):
            buf = provider.alloc(size, policy=policy)
            buf[:wire.FRAME_HEADER_SIZE] = wire.pack_frame_header(h)
            buf[wire.FRAME_HEADER_SIZE:] = img.tobytes()
            cam.put(buf)

    def close():
        cam.undeclare()
        tgt.undeclare()
        session.close()

    return (put_frame, lambda stamp: tgt.put(wire.pack_target(stamp, (0.0,) * 11)),
            lambda: bool(cam.matching_status.matching), close)


def run_pub(args: argparse.Namespace) -> int:
    put_frame, put_target, matching, close = _publisher(args.variant, args.listen, args.shm_frames)
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind(("127.0.0.1", args.udp_port))
    udp.settimeout(2.0)
    rng = np.random.default_rng(3)
    images = [rng.integers(0, 256, (HEIGHT, WIDTH), dtype=np.uint8) for _ in range(4)]
    deadline = time.monotonic() + 10.0
    while not matching():
        if time.monotonic() > deadline:
            close()
            print(json.dumps({"error": "no subscriber matched within 10 s"}))
            return 1
        time.sleep(0.005)
    put_us, oneway_us, rtt_us, cb_us = [], [], [], []
    lost = 0
    min_interval = args.min_interval_ms * 1e-3
    last = 0.0
    cpu0 = 0.0
    total = args.warmup + args.frames
    try:
        for seq in range(total):
            if seq == args.warmup:
                cpu0 = cpu_s()
            wait = last + min_interval - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            hdr = wire.FrameHeader(seq, seq * 20_000, WIDTH, HEIGHT, "mono8", 528.7, 528.7, 320.0, 240.0)
            t0 = time.monotonic()
            put_frame(hdr, images[seq % len(images)])
            t1 = time.monotonic()
            put_target(seq * 20_000)
            last = t0
            answered = False
            while not answered:
                try:
                    data = udp.recv(64)
                except socket.timeout:
                    lost += 1
                    break
                rseq, received, ready = REPLY.unpack(data)
                answered = rseq == seq     # a late answer to a lost frame is skipped
            t2 = time.monotonic()
            if seq >= args.warmup and answered:
                put_us.append((t1 - t0) * 1e6)
                oneway_us.append((ready - t0) * 1e6)
                cb_us.append((received - t0) * 1e6)
                rtt_us.append((t2 - t0) * 1e6)
        cpu1 = cpu_s()
    finally:
        close()
    n = len(put_us)
    print(json.dumps({"cpu_s": cpu1 - cpu0, "frames": n, "lost": lost,
                      "put_med": pct(put_us, 50), "put_p90": pct(put_us, 90),
                      "oneway_med": pct(oneway_us, 50), "oneway_p99": pct(oneway_us, 99),
                      "callback_med": pct(cb_us, 50),
                      "rtt_med": pct(rtt_us, 50), "rtt_p99": pct(rtt_us, 99)}))
    return 0


# ------------------------------------------------------------------------------------------
# orchestration


def run_variant(variant: str, frames: int, warmup: int, min_interval_ms: float, shm_frames: int) -> dict:
    endpoint = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    udp_port = free_port(socket.SOCK_DGRAM)
    me = [sys.executable, str(Path(__file__).resolve())]
    common = ["--frames", str(frames), "--warmup", str(warmup), "--udp-port", str(udp_port)]
    pub = subprocess.Popen(me + ["--role", "pub", "--variant", variant, "--listen", endpoint,
                                 "--min-interval-ms", str(min_interval_ms), "--shm-frames", str(shm_frames)] + common,
                           stdout=subprocess.PIPE, text=True, cwd=ROOT)
    time.sleep(0.2)  # the listener first (the subscriber would retry anyway)
    sub_cmd = me + ["--role", "sub", "--connect", endpoint] + common
    if variant in SUB_SHM_OFF:
        sub_cmd.append("--no-shm")
    sub = subprocess.Popen(sub_cmd, stdout=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        pub_out, _ = pub.communicate(timeout=120)
        sub_out, _ = sub.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        pub.kill()
        sub.kill()
        raise RuntimeError(f"variant {variant}: timed out")
    p = json.loads(pub_out.strip().splitlines()[-1])
    s = json.loads(sub_out.strip().splitlines()[-1])
    if "error" in p:
        raise RuntimeError(f"variant {variant}: {p['error']}")
    p["cpu_pub_us"] = p.pop("cpu_s") / max(p["frames"], 1) * 1e6
    p["cpu_sub_us"] = s["cpu_s"] / max(p["frames"], 1) * 1e6
    p["rejected"] = s["rejected"]
    p["shm_frames"] = s["shm_frames"]
    return p


COLUMNS = (("put_med", "put med"), ("put_p90", "put p90"), ("callback_med", "callback med"), ("oneway_med", "one-way med"),
           ("oneway_p99", "one-way p99"), ("rtt_med", "rtt med"), ("rtt_p99", "rtt p99"),
           ("cpu_pub_us", "cpu pub"), ("cpu_sub_us", "cpu sub"))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--role", choices=("main", "pub", "sub"), default="main", help=argparse.SUPPRESS)
    ap.add_argument("--variant", default="bytes", help=argparse.SUPPRESS)
    ap.add_argument("--listen", help=argparse.SUPPRESS)
    ap.add_argument("--connect", help=argparse.SUPPRESS)
    ap.add_argument("--udp-port", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--no-shm", dest="shm", action="store_false", help=argparse.SUPPRESS)
    ap.add_argument("--frames", type=int, default=1500, help="measured frames per round (default %(default)s)")
    ap.add_argument("--warmup", type=int, default=100, help="unmeasured frames first (default %(default)s)")
    ap.add_argument("--rounds", type=int, default=3, help="rounds per variant, interleaved (default %(default)s)")
    ap.add_argument("--min-interval-ms", type=float, default=1.0,
                    help="at most one frame per this interval (default %(default)s ms)")
    ap.add_argument("--shm-frames", type=int, default=8,
                    help="buffers of the SHM provider (shm, plant variants; default %(default)s)")
    ap.add_argument("--variants", default=",".join(VARIANTS),
                    help="comma-separated subset of " + ", ".join(VARIANTS))
    args = ap.parse_args()
    if args.role == "pub":
        return run_pub(args)
    if args.role == "sub":
        return run_sub(args)

    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    bad = [v for v in variants if v not in VARIANTS]
    if bad:
        ap.error(f"unknown variants {bad}; choose from {VARIANTS}")
    results: dict[str, list[dict]] = {v: [] for v in variants}
    for r in range(args.rounds):
        for v in variants:
            res = run_variant(v, args.frames, args.warmup, args.min_interval_ms, args.shm_frames)
            results[v].append(res)
            print(f"# round {r + 1} {v}: " + ", ".join(f"{k} {res[k]:.0f}" for k, _ in COLUMNS)
                  + f", lost {res['lost']}, shm frames at sub {res['shm_frames']}", file=sys.stderr)
    print(f"640x480 mono8 frames ({wire.FRAME_HEADER_SIZE + WIDTH * HEIGHT} B), {args.frames} frames x "
          f"{args.rounds} rounds per variant, ping-pong, <= {1000 / args.min_interval_ms:.0f} frames/s; "
          f"medians over rounds; us per frame; {os.cpu_count()} CPUs")
    print()
    print("| variant | " + " | ".join(name for _, name in COLUMNS) + " | lost | shm at sub |")
    print("|---|" + "---:|" * (len(COLUMNS) + 2))
    for v in variants:
        rows = results[v]
        cells = [f"{statistics.median(r[k] for r in rows):.0f}" for k, _ in COLUMNS]
        lost = sum(r["lost"] for r in rows)
        shm_frames = statistics.median(r["shm_frames"] for r in rows)
        print(f"| {v} | " + " | ".join(cells) + f" | {lost} | {shm_frames:.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
