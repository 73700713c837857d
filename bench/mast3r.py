"""Benchmark of our MASt3R at full size with random weights: encode, decode one pair, heads.

Reports per-stage wall time (best of ``--repeat``), peak memory (CPU: growth of the peak RSS;
CUDA: max allocated above the weights), FLOPs counted on the meta device with FlopCounterMode
beside the reference counts at 512x384 (MASt3R-SLAM's input), and the achieved GFLOP/s. Ends with one JSON line.

    python bench/mast3r.py            # 512x384, the MASt3R-SLAM input
    python bench/mast3r.py --quick    # 256x192
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import torch
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.machine import print_machine  # noqa: E402
from gtsam_mamd.prior.mast3r import Mast3r  # noqa: E402

SPEC_GFLOP_512x384 = {"encode": 523.0, "decoder": 437.3, "heads": 2 * 276.9}


def random_model(device: torch.device, precision: str) -> Mast3r:
    """Full-size MASt3R with N(0, 0.02) weights (LayerNorm scales 1), built directly on ``device``."""
    with torch.device("meta"):
        model = Mast3r(precision=precision)
    model = model.to_empty(device=device).eval()
    g = torch.Generator(device=device).manual_seed(0)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if "norm" in name and name.endswith(".weight"):
                p.fill_(1.0)
            else:
                p.normal_(0.0, 0.02, generator=g)
    return model


def flops(model_fn) -> float:
    with FlopCounterMode(display=False) as counter:
        model_fn()
    return counter.get_total_flops()


def peak_rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20


class Stage:
    """Times a callable (best of ``repeat`` after one warm-up) and its peak memory growth
    (warm-up included; stages run in order, so a later stage only shows what it adds)."""

    def __init__(self, device: torch.device, repeat: int):
        self.device, self.repeat = device, repeat

    def __call__(self, fn):
        cuda = self.device.type == "cuda"
        if cuda:
            torch.cuda.synchronize()
            base = torch.cuda.memory_allocated()
            torch.cuda.reset_peak_memory_stats()
        rss0 = peak_rss_gb()
        out = fn()
        times = []
        for _ in range(self.repeat):
            t0 = time.perf_counter()
            out = fn()
            if cuda:
                torch.cuda.synchronize()
            times.append(time.perf_counter() - t0)
        mem = (torch.cuda.max_memory_allocated() - base) / 2 ** 30 if cuda else peak_rss_gb() - rss0
        return out, min(times), mem


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="256x192 input instead of 512x384")
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--precision", default="auto", choices=["auto", "fp32", "fp16", "bf16"])
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    H, W = (192, 256) if args.quick else (384, 512)
    grid = (H // 16, W // 16)
    info = print_machine()

    with torch.device("meta"):
        meta = Mast3r().eval()
    x_meta = torch.zeros(1, 3, H, W, device="meta")
    f_meta = meta.encode(x_meta)
    t_meta = meta.decoder(f_meta, f_meta, grid)
    gflop = {"encode": flops(lambda: meta.encode(x_meta)) / 1e9,
             "decoder": flops(lambda: meta.decoder(f_meta, f_meta, grid)) / 1e9,
             "heads": flops(lambda: (meta.head(1, t_meta[0], grid), meta.head(2, t_meta[1], grid))) / 1e9}

    rss_before = peak_rss_gb()
    t0 = time.perf_counter()
    model = random_model(device, args.precision)
    build_s = time.perf_counter() - t0
    amp = model.amp_dtype()
    print(f"input {W}x{H} (WxH, {grid[0] * grid[1]} tokens), device {device}, encoder/decoder "
          f"{'fp32' if amp is None else str(amp).removeprefix('torch.')}, heads fp32; "
          f"model built in {build_s:.1f} s, peak RSS {rss_before:.2f} -> {peak_rss_gb():.2f} GB")

    g = torch.Generator().manual_seed(1)
    images = (torch.rand(2, 3, H, W, generator=g) * 2 - 1).to(device)
    stage = Stage(device, args.repeat)
    feat, enc_s, enc_mem = stage(lambda: model.encode(images[:1]))
    feat_j = model.encode(images[1:])
    tokens, dec_s, dec_mem = stage(lambda: model.decoder(feat, feat_j, grid))
    _, heads_s, heads_mem = stage(lambda: (model.head(1, tokens[0], grid), model.head(2, tokens[1], grid)))
    _, pair_s, pair_mem = stage(lambda: model.decode(feat, feat_j, (H, W)))

    times = {"encode": enc_s, "decoder": dec_s, "heads": heads_s}
    mems = {"encode": enc_mem, "decoder": dec_mem, "heads": heads_mem}
    mem_kind = "CUDA max allocated above start" if device.type == "cuda" else "peak RSS growth"
    print(f"\n{'stage':<10}{'time s':>10}{'GFLOP':>10}{'spec GFLOP':>12}{'GFLOP/s':>10}{'mem GB':>9}  ({mem_kind})")
    for k in times:
        spec = f"{SPEC_GFLOP_512x384[k]:.1f}" if not args.quick else "-"
        print(f"{k:<10}{times[k]:>10.3f}{gflop[k]:>10.1f}{spec:>12}{gflop[k] / times[k]:>10.1f}{mems[k]:>9.2f}")
    pair_gflop = gflop["decoder"] + gflop["heads"]
    print(f"{'decode()':<10}{pair_s:>10.3f}{pair_gflop:>10.1f}{'':>12}{pair_gflop / pair_s:>10.1f}{pair_mem:>9.2f}"
          "  (decoder + both heads, one call)")
    track_s = enc_s + pair_s
    print(f"\ntracking step (encode + decode) {track_s:.2f} s; symmetric edge (2 orders) ~{2 * pair_s:.2f} s")
    print(f"ratios: decoder/encode {dec_s / enc_s:.2f}, heads/decoder {heads_s / dec_s:.2f}, "
          f"heads share of decode() {heads_s / pair_s:.2f}")
    print(json.dumps({
        "bench": "mast3r", "device": str(device), "machine": info, "input_wh": [W, H],
        "precision": "fp32" if amp is None else str(amp).removeprefix("torch."),
        "encode_s": round(enc_s, 4), "decoder_s": round(dec_s, 4), "heads_s": round(heads_s, 4),
        "decode_pair_s": round(pair_s, 4), "tracking_step_s": round(track_s, 4),
        "gflop": {k: round(v, 1) for k, v in gflop.items()},
        "gflops_per_s": {k: round(gflop[k] / times[k], 1) for k in times},
        "mem_gb": {k: round(v, 3) for k, v in mems.items()}, "peak_rss_gb": round(peak_rss_gb(), 2),
    }))


if __name__ == "__main__":
    main()
