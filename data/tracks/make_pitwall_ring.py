#!/usr/bin/env python3
"""Generates pitwall-ring.csv, pitwall's own default circuit (pure Python, no dependencies).

The circuit is drawn as a curvature profile: straights, constant-radius arcs and clothoid
transitions between them (curvature varies linearly over `TRANSITION_M`), integrated to a centre
line. Three free values (the length of two straights and the angle of the last corner) are
solved by Newton's method so that the loop closes in position and heading. Elevation is a sum
of smooth waves (grade within about +-5 %), banking is applied on three corners, widths vary.

Run: python3 data/tracks/make_pitwall_ring.py > data/tracks/pitwall-ring.csv
"""
import math
import sys

TRANSITION_M = 30.0   # clothoid length between segments of different curvature
STEP_M = 5.0          # spacing of the output points (as in the TUM database)

# (name, kind, length_m or angle_deg, radius_m): kind "S" straight (length), "R"/"L" right/left
# arc (angle in degrees, radius). The driving direction is clockwise overall (net -360 deg).
LAYOUT = [
    ("main straight", "S", 950.0, None),      # solved
    ("T1 hairpin", "R", 170.0, 17.0),
    ("T1 exit", "S", 230.0, None),
    ("T2 fast left", "L", 45.0, 260.0),
    ("T3 fast right", "R", 50.0, 210.0),
    ("short straight", "S", 260.0, None),
    ("T4 chicane in", "R", 45.0, 32.0),
    ("T5 chicane mid", "L", 90.0, 30.0),
    ("T6 chicane out", "R", 45.0, 32.0),
    ("chicane exit", "S", 320.0, None),
    ("T7 medium right", "R", 80.0, 60.0),
    ("link", "S", 180.0, None),
    ("T8 left", "L", 90.0, 85.0),
    ("back straight", "S", 560.0, None),
    ("T9 hairpin", "R", 150.0, 15.0),
    ("T9 exit", "S", 280.0, None),
    ("T10 sweeper", "R", 30.0, 160.0),
    ("T11 kink left", "L", 30.0, 300.0),
    ("T12 right", "R", 80.0, 95.0),
    ("run to the final corner", "S", 250.0, None),  # solved
    ("T13 final left", "L", 40.0, 150.0),     # solved (angle)
]
SOLVE = [0, 19, 20]


def segments(layout):
    """(start_s, length, kappa) of every segment."""
    out = []
    s = 0.0
    for _, kind, a, r in layout:
        if kind == "S":
            length, k = a, 0.0
        else:
            length = math.radians(a) * r
            k = (1.0 / r) * (1.0 if kind == "L" else -1.0)
        out.append((s, length, k))
        s += length
    return out, s


def kappa_at(s, segs, total):
    """Curvature at s: each segment's constant curvature, with a linear ramp of length
    TRANSITION_M centred on every junction (the ramps are antisymmetric, so the heading change
    of each segment stays kappa * length)."""
    s = s % total
    lo, hi = 0, len(segs) - 1
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if segs[mid][0] <= s:
            lo = mid
        else:
            hi = mid - 1
    i = lo
    nseg = len(segs)
    start, length, k = segs[i]
    kp = segs[i - 1][2]
    kn = segs[(i + 1) % nseg][2]
    # Transition length at each junction: never more than half of either neighbour, so ramps
    # never overlap inside a short segment.
    t_in = min(TRANSITION_M, 0.5 * length, 0.5 * segs[i - 1][1])
    t_out = min(TRANSITION_M, 0.5 * length, 0.5 * segs[(i + 1) % nseg][1])
    if s - start < 0.5 * t_in:
        return kp + (k - kp) * (0.5 + (s - start) / t_in)
    if start + length - s < 0.5 * t_out:
        return k + (kn - k) * (0.5 - (start + length - s) / t_out)
    return k


def integrate(layout, ds=0.25):
    segs, total = segments(layout)
    pts = []
    x = y = 0.0
    psi = 0.0
    n = int(round(total / ds))
    ds = total / n
    # Start on the main straight heading +x; midpoint rule (exact for the heading, as the
    # curvature is piecewise linear and the step is fine).
    for i in range(n):
        s = i * ds
        pts.append((s, x, y, psi))
        km = kappa_at(s + 0.5 * ds, segs, total)
        psi_mid = psi + 0.5 * ds * kappa_at(s + 0.25 * ds, segs, total)
        x += ds * math.cos(psi_mid)
        y += ds * math.sin(psi_mid)
        psi += ds * km
    return pts, (x, y, psi), total


def closure(params):
    lay = [list(e) for e in LAYOUT]
    lay[SOLVE[0]][2] = params[0]
    lay[SOLVE[1]][2] = params[1]
    lay[SOLVE[2]][2] = params[2]
    _, (x, y, _), _ = integrate(lay, ds=0.2)
    segs, _ = segments(lay)
    # The heading change is exactly the sum of kappa * length (the ramps are antisymmetric).
    psi = sum(length * k for _, length, k in segs)
    return [x, y, psi + 2.0 * math.pi], lay


def solve():
    p = [LAYOUT[i][2] for i in SOLVE]
    for _ in range(30):
        f, _ = closure(p)
        if max(abs(f[0]), abs(f[1]), abs(f[2]) * 100) < 1e-6:
            break
        jac = []
        for k in range(3):
            h = 0.1
            q = list(p)
            q[k] += h
            fk, _ = closure(q)
            jac.append([(fk[i] - f[i]) / h for i in range(3)])
        # Solve J^T-columns system: J[i][k] = d f_i / d p_k
        a = [[jac[k][i] for k in range(3)] for i in range(3)]
        dp = gauss(a, [-v for v in f])
        p = [p[i] + dp[i] for i in range(3)]
    return p


def gauss(a, b):
    n = len(b)
    m = [row[:] + [b[i]] for i, row in enumerate(a)]
    for c in range(n):
        piv = max(range(c, n), key=lambda r: abs(m[r][c]))
        m[c], m[piv] = m[piv], m[c]
        for r in range(n):
            if r != c:
                f = m[r][c] / m[c][c]
                for k in range(c, n + 1):
                    m[r][k] -= f * m[c][k]
    return [m[i][n] / m[i][i] for i in range(n)]


def main():
    p = solve()
    f, lay = closure(p)
    pts, _, total = integrate(lay, ds=0.25)
    segs, _ = segments(lay)
    n_out = int(round(total / STEP_M))
    step = total / n_out
    out = []
    for i in range(n_out):
        s = i * step
        k = min(int(round(s / 0.25)), len(pts) - 1)
        _, x, y, _ = pts[k]
        # Elevation: smooth waves (m); grade = dz/ds stays within ~5 %.
        u = 2.0 * math.pi * s / total
        z = 12.0 * math.sin(u) + 5.0 * math.sin(3.0 * u + 0.7) + 2.0 * math.cos(5.0 * u)
        # Widths: 12 m nominal, wider in the hairpins and the chicane.
        kap = abs(kappa_at(s, segs, total))
        w = 6.0 + 2.0 * min(1.0, kap * 15.0)
        # Banking (rad, positive = left edge lower): on the T3 sweeper and the T10 sweeper
        # (right-hand: a helpful bank lowers the right edge, i.e. negative), and the T9 hairpin.
        bank = 0.0
        s_seg = 0.0
        for name, kind, a, r in lay:
            length = a if kind == "S" else math.radians(a) * r
            if name in ("T3 fast right", "T10 sweeper", "T9 hairpin") and s_seg <= s < s_seg + length:
                frac = (s - s_seg) / length
                amp = {"T3 fast right": 0.07, "T10 sweeper": 0.05, "T9 hairpin": 0.09}[name]
                bank = -amp * math.sin(math.pi * frac) ** 2
            s_seg += length
        out.append((x, y, w, w, z, bank))
    sys.stderr.write(
        "solved: %s = %.1f, %s = %.1f, %s = %.1f; length %.1f m; closure %s\n"
        % (LAYOUT[SOLVE[0]][0], p[0], LAYOUT[SOLVE[1]][0], p[1], LAYOUT[SOLVE[2]][0], p[2], total,
           ["%.2e" % v for v in f])
    )
    print("# x_m,y_m,w_tr_right_m,w_tr_left_m,z_m,bank_rad")
    for x, y, wr, wl, z, b in out:
        print("%.4f,%.4f,%.3f,%.3f,%.3f,%.5f" % (x, y, wr, wl, z, b))


if __name__ == "__main__":
    main()
