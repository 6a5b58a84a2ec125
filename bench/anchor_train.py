"""The anchor for `moldy bench train`: one epoch of a plain PyTorch training loop at the paper's grub shape
(150k samples split 80/20, batch 512, 12 -> 1024 -> 8 ReLU, Smooth L1, Adam), on the same machine and in the same
session as the bench, so that its row compares with moldy's in one place. Run it with the project's torch:

    .venv/bin/python bench/anchor_train.py            # every instruction set libtorch finds
    ATEN_CPU_CAPABILITY=avx2 MKL_ENABLE_INSTRUCTIONS=AVX2 .venv/bin/python bench/anchor_train.py

It prints the best of three epochs (this machine's noise only ever adds time).
"""

import os
import time

import torch


def main() -> None:
    torch.manual_seed(0)
    torch.set_num_threads(os.cpu_count() or 1)
    x = torch.randn(150_000, 12)
    y = torch.randn(150_000, 8)
    train_x, val_x = x[:120_000], x[120_000:]
    train_y, val_y = y[:120_000], y[120_000:]
    model = torch.nn.Sequential(torch.nn.Linear(12, 1024), torch.nn.ReLU(), torch.nn.Linear(1024, 8))
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    loss_fn = torch.nn.SmoothL1Loss()
    best = float("inf")
    for _ in range(3):
        start = time.perf_counter()
        order = torch.randperm(train_x.shape[0])
        for i in range(0, train_x.shape[0], 512):
            rows = order[i : i + 512]
            optimizer.zero_grad(set_to_none=True)
            loss = loss_fn(model(train_x[rows]), train_y[rows])
            loss.backward()
            optimizer.step()
        with torch.no_grad():
            for i in range(0, val_x.shape[0], 512):
                loss_fn(model(val_x[i : i + 512]), val_y[i : i + 512])
        best = min(best, time.perf_counter() - start)
    capability = torch.backends.cpu.get_cpu_capability()
    print(f"anchor: plain PyTorch loop, one epoch: {best * 1e3:.1f} ms (torch {torch.__version__}, {capability})")


if __name__ == "__main__":
    main()
