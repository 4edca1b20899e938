"""Decoder + kinematics forward/backward at batch B (argv[1]): eager against torch.compile."""
import sys
import time

import torch

from maskcontrol.generation.pipeline import MaskControlPipeline
from maskcontrol.generation.generate import decode_latent

torch.set_num_threads(2)
pipe = MaskControlPipeline.from_pretrained()
m = pipe.models
B = int(sys.argv[1]) if len(sys.argv) > 1 else 1
lengths = torch.full((B,), 196)
lat = torch.randn(B, 49, 256)
tgt = torch.randn(B, 196, 22, 3)
def f(x):
    j = decode_latent(m, x, lengths)[1]
    return ((j - tgt) ** 2).mean()
def step(fn):
    x = lat.clone().requires_grad_(True)
    l = fn(x); (g,) = torch.autograd.grad(l, x); return g
for name, fn in [("eager", f)]:
    for _ in range(3): step(fn)
    t = time.perf_counter(); n = 20
    for _ in range(n): step(fn)
    print(name, (time.perf_counter() - t) / n * 1000, "ms/eval", flush=True)
t = time.perf_counter()
cf = torch.compile(f, dynamic=False)
step(cf); print("compile", time.perf_counter() - t, "s", flush=True)
for _ in range(3): step(cf)
t = time.perf_counter(); n = 20
for _ in range(n): step(cf)
print("compiled", (time.perf_counter() - t) / n * 1000, "ms/eval", flush=True)
print("max diff", (step(f) - step(cf)).abs().max().item())
