#!/usr/bin/env python3
"""The trainer's training step in PyTorch: the same policy, loss and Adam as
`d2ah-train bench-step` (trainer/src/bench.rs, trainer/src/policy.rs), timed the same way.

Network (policy.rs): encoder conv 32 8x8/4, conv 64 4x4/2, conv 64 3x3/1 (ReLU) on the
3x72x128 screen -> 64x5x12; mask net conv 32 3x3 pad 1 (ReLU), conv 1 1x1 (sigmoid); the
rest sees (1+m)*f; dense 3840->512 (ReLU), HUD dense 16->64 (ReLU), trunk 576->512 (ReLU),
heads option 4, action 4*A, value 1+4, aux 2 (linear). The projection g (two 64->64 3x3
convs) is built too but, as in bench.rs, not part of the loss, so Adam leaves it alone.
Init: uniform, He bound for ReLU layers, LeCun otherwise, gain 0.01 on the option and
action heads, zero biases (values differ from candle's seeded draw; shapes and kinds match).

Loss (bench.rs ppo_like_loss): clipped surrogate (0.9..1.1) of the joint option+action
log-probability, value error of the controller's and the chosen worker's values (x0.5),
entropy bonus (x0.01) of both categoricals, aux BCE with logits, mask L1 (x0.01).
Adam: lr 1e-4, betas (0.9, 0.999), eps 1e-8, no weight decay, no clipping.

Each step: forward + loss, backward, Adam; `--warmup` untimed steps, then `--iters`
timed ones; prints one line and writes JSON (median/mean/min and per-phase medians).
"""

import argparse
import json
import statistics
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

SCREEN = (3, 72, 128)
HUD_DIM = 16
WORKERS = 4
AUX = 2 + 12  # the flags, then the enemy columns
FEATURES = 64
MASK_HW = (5, 12)


def init_(layer, relu, gain=1.0):
    w = layer.weight
    fan_in = w[0].numel()
    bound = gain * ((6.0 if relu else 3.0) / fan_in) ** 0.5
    with torch.no_grad():
        w.uniform_(-bound, bound)
        layer.bias.zero_()
    return layer


class Policy(nn.Module):
    def __init__(self, action_total, hud_dim=HUD_DIM, screen_hidden=512, hud_hidden=64,
                 trunk_hidden=512, mask_hidden=32):
        super().__init__()
        c = FEATURES
        self.action_total = action_total
        self.enc = nn.ModuleList([
            init_(nn.Conv2d(SCREEN[0], 32, 8, stride=4), True),
            init_(nn.Conv2d(32, 64, 4, stride=2), True),
            init_(nn.Conv2d(64, c, 3, stride=1), True),
        ])
        self.mask1 = init_(nn.Conv2d(c, mask_hidden, 3, stride=1, padding=1), True)
        self.mask2 = init_(nn.Conv2d(mask_hidden, 1, 1), False)
        flat = c * MASK_HW[0] * MASK_HW[1]
        self.screen_fc = init_(nn.Linear(flat, screen_hidden), True)
        self.hud_fc = init_(nn.Linear(hud_dim, hud_hidden), True)
        self.trunk = init_(nn.Linear(screen_hidden + hud_hidden, trunk_hidden), True)
        self.option = init_(nn.Linear(trunk_hidden, WORKERS), False, 0.01)
        self.action = init_(nn.Linear(trunk_hidden, WORKERS * action_total), False, 0.01)
        self.value = init_(nn.Linear(trunk_hidden, 1 + WORKERS), False)
        self.aux = init_(nn.Linear(trunk_hidden, AUX), False)
        # g_psi: training only, not in this step's loss (as in bench.rs).
        self.projection = nn.ModuleList([
            init_(nn.Conv2d(c, c, 3, padding=1), True),
            init_(nn.Conv2d(c, c, 3, padding=1), False),
        ])

    def forward(self, screen, hud):
        f = screen
        for conv in self.enc:
            f = F.relu(conv(f))
        m = torch.sigmoid(self.mask2(F.relu(self.mask1(f))))
        gated = f * (1.0 + m)
        s = F.relu(self.screen_fc(gated.flatten(1)))
        h = F.relu(self.hud_fc(hud))
        t = F.relu(self.trunk(torch.cat([s, h], 1)))
        n = screen.shape[0]
        return {
            "option_logits": self.option(t),
            "action_logits": self.action(t).reshape(n, WORKERS, self.action_total),
            "values": self.value(t),
            "mask": m.squeeze(1),
            "aux_logits": self.aux(t),
            "features": f,
        }


def random_batch(n, action_total, seed):
    g = torch.Generator().manual_seed(seed)
    u = lambda *shape: torch.rand(*shape, generator=g)  # noqa: E731
    return {
        "screen": u(n, *SCREEN),
        "hud": u(n, HUD_DIM) * 2.0 - 1.0,
        "options": torch.randint(0, WORKERS, (n, 1), generator=g),
        "actions": torch.randint(0, action_total, (n, 1), generator=g),
        "old_logp": -4.0 + 3.0 * u(n),
        "advantages": u(n) * 2.0 - 1.0,
        "returns": u(n) * 2.0 - 1.0,
        "aux_labels": u(n, AUX).round(),
    }


def entropy(logp):
    return -(logp.exp() * logp).sum(-1).mean()


def ppo_like_loss(out, b):
    n = b["options"].shape[0]
    a = out["action_logits"].shape[2]
    option_logp = F.log_softmax(out["option_logits"], -1)
    worker = b["options"].unsqueeze(2).expand(n, 1, a)
    worker_logits = out["action_logits"].gather(1, worker).squeeze(1)
    action_logp = F.log_softmax(worker_logits, -1)
    logp = (option_logp.gather(1, b["options"]) + action_logp.gather(1, b["actions"])).squeeze(1)
    ratio = (logp - b["old_logp"]).exp()
    clipped = ratio.clamp(0.9, 1.1)
    surrogate = torch.minimum(ratio * b["advantages"], clipped * b["advantages"])
    policy_loss = -surrogate.mean()
    v_ctrl = out["values"][:, 0]
    v_worker = out["values"].gather(1, b["options"] + 1).squeeze(1)
    value_loss = ((v_ctrl - b["returns"]) ** 2 + (v_worker - b["returns"]) ** 2).mean()
    ent = entropy(option_logp) + entropy(action_logp)
    x = out["aux_logits"]
    bce = (x.relu() - x * b["aux_labels"] + (1.0 + (-x.abs()).exp()).log()).mean()
    mask_l1 = out["mask"].mean()
    return policy_loss + 0.5 * value_loss - 0.01 * ent + bce + 0.01 * mask_l1


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--iters", type=int, default=5)
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--action-total", type=int, default=24)
    p.add_argument("--out", default=None)
    args = p.parse_args()

    torch.set_num_threads(args.threads)
    torch.manual_seed(1)
    policy = Policy(args.action_total)
    opt = torch.optim.Adam(policy.parameters(), lr=1e-4, betas=(0.9, 0.999), eps=1e-8,
                           weight_decay=0.0)
    batch = random_batch(args.batch, args.action_total, 2)

    steps = []
    loss_value = float("nan")
    for i in range(args.warmup + args.iters):
        t0 = time.perf_counter()
        out = policy(batch["screen"], batch["hud"])
        loss = ppo_like_loss(out, batch)
        t1 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        t2 = time.perf_counter()
        opt.step()
        t3 = time.perf_counter()
        loss_value = loss.item()
        if i >= args.warmup:
            steps.append({
                "forward_ms": (t1 - t0) * 1e3,
                "backward_ms": (t2 - t1) * 1e3,
                "optimizer_ms": (t3 - t2) * 1e3,
                "total_ms": (t3 - t0) * 1e3,
            })
    totals = [s["total_ms"] for s in steps]
    phase = lambda k: statistics.median(s[k] for s in steps)  # noqa: E731
    report = {
        "batch": args.batch,
        "threads": torch.get_num_threads(),
        "iters": args.iters,
        "warmup": args.warmup,
        "action_total": args.action_total,
        "torch_version": torch.__version__,
        "parameters": sum(q.numel() for q in policy.parameters()),
        "median_ms": statistics.median(totals),
        "mean_ms": statistics.fmean(totals),
        "min_ms": min(totals),
        "forward_ms": phase("forward_ms"),
        "backward_ms": phase("backward_ms"),
        "optimizer_ms": phase("optimizer_ms"),
        "steps": steps,
        "final_loss": loss_value,
    }
    print(f"torch training step, batch {args.batch}, {report['threads']} threads, median of "
          f"{args.iters}: {report['median_ms']:.1f} ms (forward {report['forward_ms']:.1f}, "
          f"backward {report['backward_ms']:.1f}, adam {report['optimizer_ms']:.1f})")
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(report, fh, indent=2)


if __name__ == "__main__":
    main()
