"""Conv micro-benchmark on CPU: flax.linen.Conv vs the im2col-einsum Conv1d of ple_jax.models.layers
at the U-Net's shapes (k = 5, 'SAME'), one params dict driving both (Flax layout [k, C_in, C_out]).

Per shape and implementation: forward, ∂/∂x (what preference inversion back-propagates) and
∂/∂(x, w) (pretraining), each jitted; ms per call (median) and compile s. Also the stride-2 k=4
transposed conv (up-sampling): nn.ConvTranspose vs layers.ConvTranspose1d (zero insertion + 4-tap
conv) vs a polyphase form (two 2-tap convs in one einsum, no zeros; a candidate library change).

    .venv/bin/python benchmarks/conv_cpu.py
    .venv/bin/python benchmarks/conv_cpu.py --quick
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.common import compile_timed, interleaved, write_result
from benchmarks.naive_unet import conv as naive_conv, conv_transpose as naive_conv_transpose
from ple_jax.models.layers import Conv1d, ConvTranspose1d

# (B, H, C_in, C_out): the demo U-Net's levels (H = 16, mults 1-2-4; the last is the first up block,
# whose input is [h ‖ skip]), then the Diffuser-size U-Net's coarsest levels at the adapt batch U·2B = 2048.
CONV_SHAPES = [(64, 16, 32, 32), (64, 8, 64, 64), (64, 4, 128, 128), (64, 4, 256, 128)]
EXTRA_SHAPES = [(2048, 8, 128, 128), (2048, 4, 256, 256), (2048, 4, 512, 256)]
UP_SHAPES = [(64, 8, 64, 64), (64, 4, 128, 128), (2048, 4, 256, 256)]  # (B, H, C, F): [B, H, C] -> [B, 2H, F]


def polyphase_conv_transpose(x, kernel, bias):
    """= layers.ConvTranspose1d (k = 4, stride 2): out[2s] = x[s]w1 + x[s+1]w3, out[2s+1] = x[s]w0 + x[s+1]w2."""
    b_, h, c = x.shape
    f = kernel.shape[-1]
    xn = jnp.pad(x, ((0, 0), (0, 1), (0, 0)))[:, 1:]
    cols = jnp.stack([x, xn], axis=2)  # [B, H, 2, C]
    w = jnp.concatenate([kernel[jnp.array([1, 3])], kernel[jnp.array([0, 2])]], axis=-1)  # [2, C, 2F]: even ‖ odd
    return (jnp.einsum("bhkc,kcf->bhf", cols, w).reshape(b_, h, 2, f) + bias).reshape(b_, 2 * h, f)


def _fns(apply):
    """forward, grad wrt x, grad wrt (x, params) of apply(params, x) under a fixed random cotangent."""
    fwd = lambda p, x, ct: apply(p, x)
    loss = lambda p, x, ct: jnp.vdot(apply(p, x), ct)
    dx = lambda p, x, ct: jax.grad(loss, argnums=1)(p, x, ct)
    dxw = lambda p, x, ct: jax.grad(loss, argnums=(0, 1))(p, x, ct)
    return {"forward": fwd, "grad_x": dx, "grad_x_w": dxw}


def bench_case(impls: dict, params, x, warmup: int, repeats: int, budget_s: float) -> dict:
    """impls: name -> apply(params, x). Checks they agree, then times every (impl, pass) round-robin."""
    outs = {n: np.asarray(f(params, x)) for n, f in impls.items()}
    ref = next(iter(outs.values()))
    ct = jax.random.normal(jax.random.PRNGKey(7), ref.shape)
    calls, compile_s, res = {}, {}, {}
    for n, f in impls.items():
        for pas, g in _fns(f).items():
            fn, t = compile_timed(g, params, x, ct)
            calls[(n, pas)] = (lambda fn=fn: fn(params, x, ct))
            compile_s[(n, pas)] = t["total_s"]
    timing = interleaved(calls, warmup, repeats, budget_s=budget_s)
    for n in impls:
        res[n] = {"max_abs_diff_vs_first": float(np.abs(outs[n] - ref).max())}
        for pas in ("forward", "grad_x", "grad_x_w"):
            res[n][pas] = {"ms": 1e3 * timing[(n, pas)]["median_s"], "compile_s": compile_s[(n, pas)], "run": timing[(n, pas)]}
    first = next(iter(impls))
    for n in impls:
        if n != first:
            res[n]["speedup_vs_" + first] = {p: res[first][p]["ms"] / res[n][p]["ms"] for p in ("forward", "grad_x", "grad_x_w")}
    return res


def main(argv=None) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="smoke mode: the first two shapes, 2 repeats")
    p.add_argument("--no-extra", action="store_true", help="skip the adapt-batch (B = 2048) shapes and transposed convs")
    p.add_argument("--kernel", type=int, default=5)
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--repeats", type=int, default=None, help="at most this many rounds (default 15; 2 with --quick)")
    p.add_argument("--budget", type=float, default=5.0, help="per shape: stop repeating after this many s (>= 3 rounds)")
    a = p.parse_args(argv)
    repeats = a.repeats or (2 if a.quick else 15)
    k = a.kernel
    shapes = CONV_SHAPES[:2] if a.quick else CONV_SHAPES + ([] if a.no_extra else EXTRA_SHAPES)
    up_shapes = UP_SHAPES[:1] if a.quick else ([] if a.no_extra else UP_SHAPES)

    conv_rows = []
    for (b, h, c, f) in shapes:
        x = jax.random.normal(jax.random.PRNGKey(0), (b, h, c))
        params = Conv1d(f, k).init(jax.random.PRNGKey(1), x)
        impls = {
            "flax_nn_conv": lambda p, x, f=f: naive_conv(f, k, "conv").apply(p, x),
            "im2col_conv1d": lambda p, x, f=f: Conv1d(f, k).apply(p, x),
        }
        r = bench_case(impls, params, x, a.warmup, repeats, a.budget)
        conv_rows.append({"shape_in": [b, h, c], "features": f, "kernel": k, **r})
        s = r["im2col_conv1d"]["speedup_vs_flax_nn_conv"]
        print(f"[conv] [{b},{h},{c}]->{f} k={k}: nn.Conv {r['flax_nn_conv']['forward']['ms']:.3f} ms, im2col "
              f"{r['im2col_conv1d']['forward']['ms']:.3f} ms (fwd x{s['forward']:.1f}, dx x{s['grad_x']:.1f}, dxw x{s['grad_x_w']:.1f})", flush=True)

    up_rows = []
    for (b, h, c, f) in up_shapes:
        x = jax.random.normal(jax.random.PRNGKey(0), (b, h, c))
        params = ConvTranspose1d(f, 4).init(jax.random.PRNGKey(1), x)
        impls = {
            "flax_nn_conv_transpose": lambda p, x, f=f: naive_conv_transpose(f, "up").apply(p, x),
            "zero_insert_conv_transpose1d": lambda p, x, f=f: ConvTranspose1d(f, 4).apply(p, x),
            "polyphase": lambda p, x: polyphase_conv_transpose(x, p["params"]["kernel"], p["params"]["bias"]),
        }
        r = bench_case(impls, params, x, a.warmup, repeats, a.budget)
        up_rows.append({"shape_in": [b, h, c], "features": f, "kernel": 4, "stride": 2, **r})
        print(f"[up] [{b},{h},{c}]->{f}: " + ", ".join(f"{n} {r[n]['forward']['ms']:.3f}/{r[n]['grad_x']['ms']:.3f} ms (fwd/dx)" for n in impls), flush=True)

    payload = {
        "what": "1-D conv implementations on XLA:CPU; ms per jitted call (median), compile s per jitted function",
        "max_repeats": repeats, "budget_s_per_shape": a.budget,
        "conv": conv_rows,
        "conv_transpose": up_rows,
    }
    write_result("conv_cpu", "conv_cpu.py", argv, a.quick, payload)
    return payload


if __name__ == "__main__":
    main()
