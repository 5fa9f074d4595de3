"""The original SymGrasp networks, built with e2cnn 0.1.7 from sections 2.1-2.3 and 3.4 of
original-implementation.md, and the time of one SGD step on batch 8: q1 forward, q2 forward on
the 8 executed crops, q2 forward without gradients on the 8 x 10 crops of L1'', Huber losses,
backward, gradient clamp +-1, Adam (lr 1e-4, weight decay 1e-5) on both networks.

A measurement to compare against `symgrasp bench train --preset paper`, not part of symgrasp
(no symgrasp command runs Python). It does the step's network work and nothing else (the
original also stacks its batch and builds the crops on the CPU), so it is a lower bound on the
original's step. Set-up and use (docs/experiments.md, stop 41):

    python3 -m venv /tmp/pt && /tmp/pt/bin/pip install torch==2.15.0 "numpy<2" scipy sympy
    /tmp/pt/bin/pip install --no-deps e2cnn==0.1.7
    /tmp/pt/bin/python -W ignore original_sgd_step.py step THREADS STEPS   # median of STEPS after one
    /tmp/pt/bin/python -W ignore original_sgd_step.py parts THREADS REPS   # the parts of the step
    /tmp/pt/bin/python -W ignore original_sgd_step.py flops                # multiply-adds per part

Building the two networks (e2cnn's basis construction) takes about two minutes.
"""
import json
import statistics
import sys
import time

import torch
import torch.nn.functional as F
from e2cnn import gspaces
from e2cnn import nn as enn



def reg(g, n):
    return enn.FieldType(g, n * [g.regular_repr])


class ResBlock(enn.EquivariantModule):
    """EquiResBlock: conv -> ReLU -> conv -> + skip -> ReLU; the skip is a kxk conv when widths differ."""

    def __init__(self, g, fin, fhid, k):
        super().__init__()
        tin, thid = reg(g, fin), reg(g, fhid)
        self.in_type, self.out_type = tin, thid
        p = (k - 1) // 2
        self.c1 = enn.SequentialModule(enn.R2Conv(tin, thid, k, padding=p), enn.ReLU(thid, inplace=True))
        self.c2 = enn.R2Conv(thid, thid, k, padding=p)
        self.relu = enn.ReLU(thid, inplace=True)
        self.skip = None if fin == fhid else enn.R2Conv(tin, thid, k, padding=p)

    def forward(self, x):
        out = self.c2(self.c1(x))
        s = x if self.skip is None else self.skip(x)
        return self.relu(out + s)

    def evaluate_output_shape(self, input_shape):
        return input_shape


class Q1(torch.nn.Module):
    """EquResUReg, D4, n_middle (16, 32, 64, 128), two-way softmax head."""

    def __init__(self):
        super().__init__()
        g = gspaces.FlipRot2dOnR2(4)
        self.g = g
        self.tin = enn.FieldType(g, [g.trivial_repr])
        self.d1 = enn.SequentialModule(enn.R2Conv(self.tin, reg(g, 16), 3, padding=1), enn.ReLU(reg(g, 16), inplace=True), ResBlock(g, 16, 16, 3))
        self.d2 = enn.SequentialModule(enn.PointwiseMaxPool(reg(g, 16), 2), ResBlock(g, 16, 32, 3))
        self.d4 = enn.SequentialModule(enn.PointwiseMaxPool(reg(g, 32), 2), ResBlock(g, 32, 64, 3))
        self.d8 = enn.SequentialModule(enn.PointwiseMaxPool(reg(g, 64), 2), ResBlock(g, 64, 128, 3))
        self.d16 = enn.SequentialModule(enn.PointwiseMaxPool(reg(g, 128), 2), ResBlock(g, 128, 128, 3))
        self.u8 = ResBlock(g, 256, 64, 3)
        self.u4 = ResBlock(g, 128, 32, 3)
        self.u2 = ResBlock(g, 64, 16, 3)
        self.u1 = ResBlock(g, 32, 16, 3)
        self.up16 = enn.R2Upsampling(reg(g, 128), 2)
        self.up8 = enn.R2Upsampling(reg(g, 64), 2)
        self.up4 = enn.R2Upsampling(reg(g, 32), 2)
        self.up2 = enn.R2Upsampling(reg(g, 16), 2)
        triv16 = enn.FieldType(g, 16 * [g.trivial_repr])
        self.head = enn.SequentialModule(
            enn.R2Conv(reg(g, 16), triv16, 3, padding=1), enn.ReLU(triv16, inplace=True),
            enn.R2Conv(triv16, enn.FieldType(g, 2 * [g.trivial_repr]), 1))

    def forward(self, hm):
        x = enn.GeometricTensor(hm, self.tin)
        a1 = self.d1(x)
        a2 = self.d2(a1)
        a4 = self.d4(a2)
        a8 = self.d8(a4)
        a16 = self.d16(a8)
        u8 = self.u8(enn.tensor_directsum([self.up16(a16), a8]))
        u4 = self.u4(enn.tensor_directsum([self.up8(u8), a4]))
        u2 = self.u2(enn.tensor_directsum([self.up4(u4), a2]))
        u1 = self.u1(enn.tensor_directsum([self.up2(u2), a1]))
        logits = self.head(u1).tensor
        return F.softmax(logits, dim=1)[:, 1]  # (B, 128, 128)


class Q2(torch.nn.Module):
    """EquShiftQ2ResN, C16, n_hidden 64, C16/C2 quotient head: 8 values per primitive."""

    def __init__(self):
        super().__init__()
        g = gspaces.Rot2dOnR2(16)
        self.tin = enn.FieldType(g, [g.trivial_repr])
        tq = enn.FieldType(g, 4 * [g.quotient_repr(2)])
        self.net = enn.SequentialModule(
            enn.R2Conv(self.tin, reg(g, 8), 7, padding=3), enn.ReLU(reg(g, 8), inplace=True),
            ResBlock(g, 8, 16, 5), enn.PointwiseMaxPool(reg(g, 16), 2),
            ResBlock(g, 16, 32, 3), enn.PointwiseMaxPool(reg(g, 32), 2),
            ResBlock(g, 32, 64, 3), enn.PointwiseMaxPool(reg(g, 64), 2),
            enn.R2Conv(reg(g, 64), tq, 4, padding=0))

    def forward(self, crops):
        out = self.net(enn.GeometricTensor(crops, self.tin)).tensor.reshape(crops.shape[0], 2, 2, 8)
        return F.softmax(out, dim=1)[:, 1, 0]  # (B, 8): primitive 0


def crops_at(hm_pad, pixels):
    """32x32 crops of the edge-padded heightmaps around (b, row, col), minus a per-crop reference z."""
    out = torch.stack([hm_pad[b, :, r:r + 32, c:c + 32] for b, r, c in pixels])
    z = out.amax(dim=(1, 2, 3), keepdim=True) - 0.04
    return out - z


def step(q1, q2, opt1, opt2, hm, rows, cols, angles, rewards):
    b, n = hm.shape[0], hm.shape[-1]
    opt1.zero_grad()
    opt2.zero_grad()
    q1_map = q1(hm)
    hm_pad = F.pad(hm, (16, 16, 16, 16), mode="replicate")
    q1_pred = q1_map[torch.arange(b), rows, cols]
    q2_all = q2(crops_at(hm_pad, [(i, int(rows[i]), int(cols[i])) for i in range(b)]))
    q2_pred = q2_all[torch.arange(b), angles]
    l2 = F.smooth_l1_loss(q2_pred, rewards)
    other = q2_all.detach().clone()
    other[torch.arange(b), angles] = 0
    target = torch.where(rewards > 0, rewards, other.amax(1).clamp(0, 1))
    succ, fail = rewards > 0, rewards <= 0
    l1 = F.smooth_l1_loss(q1_pred[succ], target[succ]) if succ.any() else 0
    l1 = l1 + (F.smooth_l1_loss(q1_pred[fail], target[fail]) if fail.any() else 0)
    # L1'': 10 pixels per sample without replacement from softmax(q1) over the central 96x96.
    reg_q = q1_map[:, 16:n - 16, 16:n - 16].reshape(b, -1)
    idx = torch.multinomial(F.softmax(reg_q.detach(), dim=1), 10, replacement=False)
    picks = [(i, 16 + int(j) // 96, 16 + int(j) % 96) for i in range(b) for j in idx[i]]
    with torch.no_grad():
        tb = q2(crops_at(hm_pad, picks)).amax(1).clamp(0, 1).view(b, 10)
    lb = F.smooth_l1_loss(reg_q.gather(1, idx).clamp(0, 1), tb)
    loss = l1 + lb + l2
    loss.backward()
    for net in (q1, q2):
        for p in net.parameters():
            if p.grad is not None:
                p.grad.data.clamp_(-1, 1)
    opt1.step()
    opt2.step()
    return float(loss)


def batch(g):
    hm = (torch.rand(8, 1, 128, 128, generator=g) * 0.08).float()
    rows = torch.randint(16, 112, (8,), generator=g)
    cols = torch.randint(16, 112, (8,), generator=g)
    angles = torch.randint(0, 8, (8,), generator=g)
    rewards = (torch.rand(8, generator=g) < 0.4).float()
    return hm, rows, cols, angles, rewards


def networks():
    torch.manual_seed(0)
    t0 = time.time()
    q1, q2 = Q1(), Q2()
    q1.train()
    q2.train()
    return q1, q2, time.time() - t0


def run_steps(threads, steps):
    torch.set_num_threads(threads)
    q1, q2, build_s = networks()
    n1 = sum(p.numel() for p in q1.parameters() if p.requires_grad)
    n2 = sum(p.numel() for p in q2.parameters() if p.requires_grad)
    opt1 = torch.optim.Adam(q1.parameters(), lr=1e-4, weight_decay=1e-5)
    opt2 = torch.optim.Adam(q2.parameters(), lr=1e-4, weight_decay=1e-5)
    g = torch.Generator().manual_seed(1)
    times = []
    for s in range(steps + 1):
        b = batch(g)
        t = time.time()
        loss = step(q1, q2, opt1, opt2, *b)
        dt = time.time() - t
        print(json.dumps({"step": s, "s": round(dt, 2), "loss": loss}), flush=True)
        if s > 0:
            times.append(dt)
    print(json.dumps({"torch": torch.__version__, "threads": threads, "q1_params": n1, "q2_params": n2,
                      "build_s": round(build_s, 1), "sgd_median_s": round(statistics.median(times), 2),
                      "sgd_s": [round(t, 2) for t in times]}), flush=True)


def part_inputs():
    """The two networks and the inputs the step's passes see: 8 heightmaps, 8 and 80 crops."""
    q1, q2, _ = networks()
    g = torch.Generator().manual_seed(1)
    hm = batch(g)[0]
    crops8 = torch.rand(8, 1, 32, 32, generator=g) * 0.08
    crops80 = torch.rand(80, 1, 32, 32, generator=g) * 0.08
    return q1, q2, hm, crops8, crops80


def parts():
    """The step's network passes on their own (inputs as the step's)."""
    q1, q2, hm, crops8, crops80 = part_inputs()

    def q1_fwd():
        with torch.no_grad():
            q1(hm)

    def q1_fwd_bwd():
        q1(hm).sum().backward()

    def q2_8_fwd_bwd():
        q2(crops8).sum().backward()

    def q2_80_nograd():
        with torch.no_grad():
            q2(crops80)

    return {"q1 fwd (no grad)": q1_fwd, "q1 fwd+bwd": q1_fwd_bwd, "q2 8 fwd+bwd": q2_8_fwd_bwd,
            "q2 80 nograd": q2_80_nograd}


def time_parts(threads, reps):
    torch.set_num_threads(threads)
    for name, f in parts().items():
        f()
        v = []
        for _ in range(reps):
            t = time.time()
            f()
            v.append((time.time() - t) * 1e3)
        print(json.dumps({"part": name, "threads": threads, "median_ms": round(statistics.median(v), 1)}), flush=True)


def count_flops():
    """Floating-point operations of each part (torch's FlopCounterMode; 2 per multiply-add). Its
    module tracker needs autograd, so the no-gradient parts are counted as forwards with
    gradients, which do the same arithmetic."""
    from torch.utils.flop_counter import FlopCounterMode
    torch.set_num_threads(2)
    q1, q2, hm, crops8, crops80 = part_inputs()
    counted = {"q1 fwd": lambda: q1(hm), "q1 fwd+bwd": lambda: q1(hm).sum().backward(),
               "q2 8 fwd+bwd": lambda: q2(crops8).sum().backward(), "q2 80 fwd": lambda: q2(crops80)}
    for name, f in counted.items():
        with FlopCounterMode(display=False) as fc:
            f()
        print(json.dumps({"part": name, "gflop": round(fc.get_total_flops() / 1e9, 1)}), flush=True)


def count_arg(i, default, name):
    """Positional argument i as a count of at least 1 (a median needs one value)."""
    if len(sys.argv) <= i:
        return default
    try:
        n = int(sys.argv[i])
    except ValueError:
        sys.exit(f"{name} must be a whole number, got {sys.argv[i]!r}")
    if n < 1:
        sys.exit(f"{name} must be at least 1, got {n}")
    return n


def main():
    mode = sys.argv[1] if len(sys.argv) > 1 else "step"
    if mode == "step":
        run_steps(count_arg(2, 2, "THREADS"), count_arg(3, 4, "STEPS"))
    elif mode == "parts":
        time_parts(count_arg(2, 2, "THREADS"), count_arg(3, 3, "REPS"))
    elif mode == "flops":
        count_flops()
    else:
        sys.exit(f"unknown mode {mode!r}: step, parts or flops")


if __name__ == "__main__":
    main()
