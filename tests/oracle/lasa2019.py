#!/usr/bin/env python3
"""Independent oracle for the lasa-2019 profile, written from reference/qolo-lasa-2019.md only.

Reads lines of 10 channel voltages [mV] and prints `v omega` per line, like
`qolo-intent eval --profile lasa-2019`. Used by tests/tests/intent_eval.rs to check the Rust
implementation on random inputs.
"""
import math
import sys

Z = [433, 1227, 803, 314, 906, 930, 1047, 195, 237, 159]
K = [0, 1.03, 1.07, 1.0, 1.0, 1.0, 1.0, 1.2, 1.35, 0]
R = [-2.5, -1.875, -1.25, -0.625, 0.625, 1.25, 1.875, 2.5]
T = 700
PL2, PL1, PR1, PR2 = -1.5, -0.7, 0.7, 1.5
KF = KL = KR = 1.0
KB = 0.5


def sign(x):
    return (x > 0) - (x < 0)


def mapping(u):
    x = [max(0.0, K[i] * (u[i] - Z[i])) for i in range(10)]
    a, b, c, d, e, f, g, h = x[1:9]
    s = sum(x[1:9])
    rho = 0.0 if s == 0 else sum(r * xi for r, xi in zip(R, x[1:9])) / s
    P = max(x[1:9])
    wl = math.pi / (PL2 - PL1)
    wr = math.pi / (PR2 - PR1)
    if PL1 <= rho <= PR1 and d >= T and e >= T:
        V, W = min(2500 + KF * P, 4800), 2500
    elif PL2 <= rho <= PL1 and h <= T and (c >= T or b >= T):
        V = min(2500 + KF * P / 2 + KF * P / 2 * math.sin(wl * rho + math.pi / 2 - wl * PL1), 4800)
        W = max(2500 - KL * P / 2 - KL * P / 2 * math.sin(wl * rho + math.pi / 2 - wl * PL2), 300)
    elif PR1 <= rho <= PR2 and a <= T and (f >= T or g >= T):
        V = min(2500 + KF * P / 2 + KF * P / 2 * math.sin(wr * rho + math.pi / 2 - wr * PR1), 4800)
        W = min(2500 + KR * P / 2 + KR * P / 2 * math.sin(wr * rho + math.pi / 2 - wr * PR2), 4800)
    elif rho <= PL2 and h <= T and (a >= T or b >= T):
        V, W = 2500, max(2500 + KL * P * sign(rho), 300)
    elif rho >= PR2 and a <= T and (g >= T or h >= T):
        V, W = 2500, min(2500 + KR * P * sign(rho), 4800)
    elif a >= T and h >= T and d < 300 and e < 300:
        V, W = max(2500 - KB * P, 800), 2500
    else:
        V, W = 2500, 2500
    motor_v = 2 * 1200 * V / 5000 - 1200
    v = motor_v / 12.64 * 0.152 * math.pi / 30
    motor_w = (2 * 1200 / 0.274 * W / 5000 - 1200 / 0.274) / 3.5
    w = motor_w / 12.64 * 0.152 * math.pi / 30
    return min(max(v, -0.75), 1.5), min(max(w, -4.124), 4.124)


for line in sys.stdin:
    if line.strip():
        v, w = mapping([float(t) for t in line.split()])
        print(repr(v), repr(w))
