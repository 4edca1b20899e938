"""Dilated and 1x1 convolutions: PyTorch kernels against the same maths as matrix products (fwd+bwd)."""
import time

import torch
import torch.nn.functional as F

torch.set_num_threads(2)
def manual(x, w, b, d):
    T = x.shape[-1]
    xp = F.pad(x, (d, d))
    xs = torch.cat([xp[..., k * d:k * d + T] for k in range(3)], 1)  # (B, 3C, T)
    w2 = w.permute(0, 2, 1).reshape(w.shape[0], -1)  # (O, 3C) k-major
    return torch.matmul(w2, xs) + b[:, None]
def t(fn, x, w, b, d, n=50):
    for _ in range(3):
        y = fn(x, w, b, d); y.sum().backward()
    s = time.perf_counter()
    for _ in range(n):
        y = fn(x, w, b, d); y.square().sum().backward()
    return (time.perf_counter() - s) / n * 1000
for B, T, d in [(1, 98, 3), (1, 196, 3), (32, 196, 3), (32, 32, 3), (64, 32, 9)]:
    x = torch.randn(B, 256, T, requires_grad=True); w = torch.randn(256, 256, 3); b = torch.randn(256)
    ref = F.conv1d(x, w, b, padding=d, dilation=d)
    err = (manual(x, w, b, d) - ref).abs().max().item()
    a = t(lambda x, w, b, d: F.conv1d(x, w, b, padding=d, dilation=d), x, w, b, d)
    m = t(manual, x, w, b, d)
    w1 = torch.randn(256, 256, 1)
    c1 = t(lambda x, w, b, d: F.conv1d(x, w1, b), x, w, b, d)
    l1 = t(lambda x, w, b, d: torch.matmul(w1[..., 0], x) + b[:, None], x, w, b, d)
    print(f"B{B} T{T} d{d}: conv {a:.2f} ms manual {m:.2f} ms (err {err:.1e}) | 1x1 conv {c1:.2f} matmul {l1:.2f}")
