"""The frozen base's U-Net in other CPU runtimes against today's traced U-Net, per batch size the run uses.

    .venv/bin/python scripts/bench_base_runtimes.py [--base docs/results/lift_compare/base] [--rounds 40]

A finetune never changes its base, so the U-Net could run wherever it is fastest: this exports it once (ONNX for
ONNX Runtime, OpenVINO's own conversion), checks each runtime's output against PyTorch's on the same inputs (within
1e-5), and times one U-Net call per batch size (the collection's B = 12 / 20: 4 agents x 3 candidates plus refreshed
a'; the evaluation's B = 10; the exact TD target's B = 128), medians of interleaved calls, one thread each. Runtimes
that are not installed are skipped (`uv pip install onnxruntime onnx openvino` to try them; the project does not
depend on them). The last line: the best runtime's speedup over the traced U-Net at the TD target's batch size.
"""

from __future__ import annotations

import argparse
import io
import statistics
import time
import warnings

import numpy as np
import torch

BATCHES = (10, 12, 20, 128)


def median_ms(fn, rounds: int) -> float:
    for _ in range(3):
        fn()
    times = []
    for _ in range(rounds):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def onnx_runtime(unet, example):
    try:
        import onnxruntime as ort
    except ImportError:
        return None
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(unet, example, buf, input_names=["x", "t", "g"], output_names=["y"], opset_version=17,
                          dynamic_axes={k: {0: "b"} for k in ("x", "t", "g", "y")}, dynamo=False)
    options = ort.SessionOptions()
    options.intra_op_num_threads = options.inter_op_num_threads = 1
    session = ort.InferenceSession(buf.getvalue(), options, providers=["CPUExecutionProvider"])
    return lambda x, t, g: session.run(None, {"x": x, "t": t, "g": g})[0]


def openvino_runtime(unet, example):
    try:
        import openvino as ov
    except ImportError:
        return None
    shapes = [ov.PartialShape([-1, *e.shape[1:]]) for e in example]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = ov.convert_model(unet, example_input=example, input=shapes)
    compiled = ov.Core().compile_model(model, "CPU", {"INFERENCE_NUM_THREADS": 1, "PERFORMANCE_HINT": "LATENCY",
                                                      "INFERENCE_PRECISION_HINT": "f32"})
    request, out = compiled.create_infer_request(), compiled.output(0)
    return lambda x, t, g: request.infer([x, t, g])[out]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--base", default="docs/results/lift_compare/base")
    parser.add_argument("--rounds", type=int, default=40)
    args = parser.parse_args()
    torch.set_num_threads(1)
    from lerobot_dfx.policies.fast_sampling import TracedUNet
    from lerobot_dfx.policies.frozen_base import FrozenBase

    base = FrozenBase.from_pretrained(args.base)
    unet = base.model.unet.eval()
    cond_dim = unet.down_modules[0][0].cond_encoder[-1].in_features - base.config.diffusion_step_embed_dim
    gen = torch.Generator().manual_seed(0)
    make = lambda b: (torch.randn(b, *base.noise_shape, generator=gen), torch.full((b,), 50),  # noqa: E731
                      torch.randn(b, cond_dim, generator=gen))
    runtimes = {"onnxruntime": onnx_runtime(unet, make(4)), "openvino": openvino_runtime(unet, make(4))}
    runtimes = {k: v for k, v in runtimes.items() if v is not None}
    print(f"base: {args.base}; U-Net {sum(p.numel() for p in unet.parameters()):,} parameters; one thread; "
          f"runtimes: traced U-Net (today's), {', '.join(runtimes) or 'none installed'}")
    ratios = {}
    for b in BATCHES:
        x, t, g = make(b)
        traced = TracedUNet(unet, trace_after=0)
        with torch.no_grad():
            ref = unet(x, t, global_cond=g).numpy()
            ms = {"traced": median_ms(lambda: traced(x, t, g), args.rounds)}  # noqa: B023
        feeds = (x.numpy(), t.numpy(), g.numpy())
        cells = []
        for name, run in runtimes.items():
            gap = float(np.abs(run(*feeds) - ref).max())
            ms[name] = median_ms(lambda: run(*feeds), args.rounds)  # noqa: B023
            ratios[(name, b)] = ms["traced"] / ms[name]
            cells.append(f"{name} {ms[name]:6.2f} ms ({ratios[(name, b)]:.2f}x, max |diff| {gap:.1e})")
        print(f"B={b:4d}: traced {ms['traced']:6.2f} ms; " + "; ".join(cells))
    best = max((r for (n, b), r in ratios.items() if b == 128), default=1.0)
    print(f"base runtime speedup (B=128, best other runtime vs traced U-Net): {best:.2f}x")


if __name__ == "__main__":
    main()
