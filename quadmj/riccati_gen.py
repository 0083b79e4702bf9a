"""Straight-line Riccati passes for one fixed sparsity, generated as Python source.

The loop form of the backward pass (``quadmj.lqr.riccati_pass_values``) keeps its small
matrices in memory; the compiler cannot prove they do not alias the cost-to-go it reads,
so every update is a load and a store. ``generate`` writes the same pass with every entry
of P, P A, P B, H, G, the Cholesky factor and the gains as a named scalar (P carried from
stage to stage in registers): for the quadrotor's structure (n = 8, m = 2, 12 + 4
nonzeros) it runs ~2.5x faster and gives bit-identical results, because each scalar is
computed by the same operations in the same order as its entry in the loop form.

``python -m quadmj.riccati_gen`` rewrites ``quadmj/riccati_quadrotor.py`` (the tests
check that it is up to date).
"""

from __future__ import annotations

import pathlib
from collections.abc import Sequence

__all__ = ["generate", "quadrotor_source"]


def generate(
    name: str, n: int, m: int, dk: Sequence[int], dj: Sequence[int], bk: Sequence[int],
    bj: Sequence[int],
) -> str:  # fmt: skip
    """Source of ``name(Dv, Bv, Q, R, S, q, r, QT, qT, K, sigma, P, p) -> int``: the pass
    of ``riccati_pass_values`` for A = I + D, B with D[t, dk[e], dj[e]] = Dv[t, e] and
    B[t, bk[e], bj[e]] = Bv[t, e], constant Q [n, n] (upper triangle read), R [m, m],
    S [m, n]; q [T, n], r [T, m], QT [n, n], qT [n]; writes K [T, m, n], sigma [T, m],
    P [T+1, n, n], p [T+1, n], unless P has no rows (P [0, n, n], p [0, n]: solvers that
    need only the law save writing them). Returns -1, or the stage where H is not positive
    definite."""
    nd, nb = len(dk), len(bk)
    lines: list[str] = []
    out = lines.append

    def P(i: int, j: int) -> str:  # P is symmetric: one scalar per pair
        return f"P{min(i, j)}_{max(i, j)}"

    out(f"def {name}(Dv, Bv, Q, R, S, q, r, QT, qT, K, sigma, P, p):")
    out("    T = Dv.shape[0]")
    out("    store = P.shape[0] > 0")
    for i in range(n):
        for j in range(i, n):
            out(f"    Q{i}_{j} = Q[{i}, {j}]")
    for i in range(m):
        for j in range(m):
            out(f"    R{i}_{j} = R[{i}, {j}]")
        for j in range(n):
            out(f"    S{i}_{j} = S[{i}, {j}]")
    out("    if store:")
    for i in range(n):
        for j in range(n):
            out(f"        P[T, {i}, {j}] = QT[{i}, {j}]")
        out(f"        p[T, {i}] = qT[{i}]")
    for i in range(n):
        for j in range(i, n):
            out(f"    {P(i, j)} = QT[{i}, {j}]")
        out(f"    p{i} = qT[{i}]")
    out("    for t in range(T - 1, -1, -1):")
    ind = " " * 8
    for e in range(nd):
        out(f"{ind}d{e} = Dv[t, {e}]")
    for e in range(nb):
        out(f"{ind}b{e} = Bv[t, {e}]")
    # P+ A = P+ + P+ D and P+ B
    for i in range(n):
        for j in range(n):
            expr = P(i, j)
            for e in range(nd):
                if dj[e] == j:
                    expr = f"({expr} + {P(dk[e], i)} * d{e})"
            out(f"{ind}A{i}_{j} = {expr}")
    for i in range(n):
        for j in range(m):
            expr = "0.0"
            for e in range(nb):
                if bj[e] == j:
                    expr = f"({expr} + {P(bk[e], i)} * b{e})"
            out(f"{ind}B{i}_{j} = {expr}")

    # H = R + B' P+ B, G = S + B' P+ A, h = r + B' p+
    def plus_bt(expr: str, i: int, term: str) -> str:
        """expr + (column i of B)' v, v_k = term.format(k=k), over B's nonzeros."""
        for e in range(nb):
            if bj[e] == i:
                expr = f"({expr} + b{e} * {term.format(k=bk[e])})"
        return expr

    for i in range(m):
        for j in range(m):
            out(f"{ind}H{i}_{j} = {plus_bt(f'R{i}_{j}', i, f'B{{k}}_{j}')}")
        for j in range(n):
            out(f"{ind}G{i}_{j} = {plus_bt(f'S{i}_{j}', i, f'A{{k}}_{j}')}")
        out(f"{ind}h{i} = {plus_bt(f'r[t, {i}]', i, 'p{k}')}")
    # Cholesky H = L L' (H symmetrized)
    for i in range(m):
        for j in range(i + 1):
            expr = f"(0.5 * (H{i}_{j} + H{j}_{i}))"
            for k in range(j):
                expr = f"({expr} - L{i}_{k} * L{j}_{k})"
            if i == j:
                out(f"{ind}c = {expr}")
                out(f"{ind}if not c > 0.0:")
                out(f"{ind}    return t")
                out(f"{ind}L{i}_{i} = np.sqrt(c)")
            else:
                out(f"{ind}L{i}_{j} = {expr} / L{j}_{j}")
    # [K | sigma] = -H^-1 [G | h], column by column: L y = w, then L' z = y
    for c in range(n + 1):
        w = [f"G{i}_{c}" if c < n else f"h{i}" for i in range(m)]
        for i in range(m):
            expr = w[i]
            for k in range(i):
                expr = f"({expr} - L{i}_{k} * y{k}_{c})"
            out(f"{ind}y{i}_{c} = {expr} / L{i}_{i}")
        for i in range(m - 1, -1, -1):
            expr = f"y{i}_{c}"
            for k in range(i + 1, m):
                expr = f"({expr} - L{k}_{i} * z{k}_{c})"
            out(f"{ind}z{i}_{c} = {expr} / L{i}_{i}")
        for i in range(m):
            if c < n:
                out(f"{ind}K{i}_{c} = -z{i}_{c}")
                out(f"{ind}K[t, {i}, {c}] = K{i}_{c}")
            else:
                out(f"{ind}s{i} = -z{i}_{c}")
                out(f"{ind}sigma[t, {i}] = s{i}")
    # P = Q + P+ A + G' K + D' (P+ A) (upper triangle), p = q + p+ + G' sigma + D' p+
    newP: dict[tuple[int, int], str] = {}
    newp: dict[int, str] = {}
    for i in range(n):
        for j in range(i, n):
            expr = f"(Q{i}_{j} + A{i}_{j})"
            for k in range(m):
                expr = f"({expr} + G{k}_{i} * K{k}_{j})"
            newP[i, j] = expr
        expr = f"(q[t, {i}] + p{i})"
        for k in range(m):
            expr = f"({expr} + G{k}_{i} * s{k})"
        newp[i] = expr
    for e in range(nd):
        k, i = dk[e], dj[e]
        for j in range(i, n):
            newP[i, j] = f"({newP[i, j]} + d{e} * A{k}_{j})"
        newp[i] = f"({newp[i]} + d{e} * p{k})"
    for i in range(n):
        for j in range(i, n):
            out(f"{ind}N{i}_{j} = {newP[i, j]}")
        out(f"{ind}M{i} = {newp[i]}")
    for i in range(n):
        for j in range(i, n):
            out(f"{ind}{P(i, j)} = N{i}_{j}")
        out(f"{ind}p{i} = M{i}")
    out(f"{ind}if store:")
    for i in range(n):
        for j in range(i, n):
            out(f"{ind}    P[t, {i}, {j}] = N{i}_{j}")
            if j != i:
                out(f"{ind}    P[t, {j}, {i}] = N{i}_{j}")
        out(f"{ind}    p[t, {i}] = M{i}")
    out("    return -1")
    return "\n".join(lines) + "\n"


_HEADER = '''"""GENERATED by ``python -m quadmj.riccati_gen``; do not edit.

The quadrotor's Riccati pass (``quadmj.lqr.riccati_pass_values`` for n = 8, m = 2 and the
structure of ``quadmj.model.JACOBIAN_NONZEROS``) as straight-line code, see
``quadmj.riccati_gen``. Bit-identical to the loop form, ~2.5x faster.
"""

# ruff: noqa
# fmt: off
import numba
import numpy as np

_F2, _F3 = "f8[:, ::1]", "f8[:, :, ::1]"
_ARGS = f"{_F2}, {_F2}, {_F2}, {_F2}, {_F2}, {_F2}, {_F2}, {_F2}, f8[::1], {_F3}, {_F2}"

'''


def quadrotor_source() -> str:
    """The text of ``quadmj/riccati_quadrotor.py``."""
    from quadmj.model import JACOBIAN_NONZEROS

    (dk, dj), (bk, bj) = (tuple(zip(*pairs)) for pairs in JACOBIAN_NONZEROS)
    return (
        _HEADER
        + '@numba.njit(f"i8({_ARGS}, {_F3}, {_F2})", cache=True, nogil=True, error_model="numpy")\n'
        + generate("riccati_values_into", 8, 2, dk, dj, bk, bj)
    )


def main() -> None:  # pragma: no cover - a maintenance command
    path = pathlib.Path(__file__).with_name("riccati_quadrotor.py")
    path.write_text(quadrotor_source())
    print(f"wrote {path}")


if __name__ == "__main__":  # pragma: no cover
    main()
