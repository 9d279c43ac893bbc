"""[correlation]: correlated scalar uncertain quantities through the Nataf transform (fmuq.correlation).

    [correlation]
    names = ["payload_mass", "payload_cg"]      # uncertain scalar parameters; this order is the Cholesky order
    matrix = [[1.0, 0.6], [0.6, 1.0]]
    kind = "pearson"                            # or "spearman" (rank correlation)

The germs of the named quantities become independent standard normals u (Hermite chaos); a node's physical
values are x = F^-1(Phi(L u)) for the group, every other quantity is realised as before.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from fmuq.correlation import KINDS, CorrelationError, Nataf, make_nataf

if TYPE_CHECKING:  # pragma: no cover
    from fmuq.study.reader import Reader
    from fmuq.study.schema import Study, Uncertain

CORRELATION_KEYS = {"names", "matrix", "kind"}


def read_correlation(r: Reader, t: dict, uncertain: list[Uncertain]) -> Nataf | None:
    """The Nataf transform of the [correlation] table (None without one); one-line StudyError otherwise."""
    if not t:
        return None
    r.keys("[correlation]", t, CORRELATION_KEYS)
    for key in ("names", "matrix"):
        if key not in t:
            raise r.fail("[correlation]", f"missing key {key!r} (names: the correlated uncertain quantities, "
                                          "matrix: their correlation matrix)")
    names = t["names"]
    if not isinstance(names, list) or len(names) < 2 or not all(isinstance(n, str) for n in names):
        raise r.fail("[correlation] names", f"must be an array of at least 2 uncertain names, got {names!r}")
    kind = r.string("[correlation] kind", t.get("kind", "pearson"), KINDS)
    by_name = {u.name: u for u in uncertain}
    marginals = []
    for name in names:
        u = by_name.get(name)
        if u is None:
            raise r.fail("[correlation] names", f"{name!r} is not an [uncertain] quantity; valid: "
                                                f"{', '.join(sorted(by_name)) or 'none'}")
        if u.kind != "parameter" or u.distribution is None:
            raise r.fail("[correlation] names", f"{name!r} is an uncertain input table; only scalar uncertain "
                                                "parameters can be correlated")
        marginals.append(u.distribution)
    try:
        return make_nataf(names, marginals, t["matrix"], kind, where="[correlation]")
    except CorrelationError as exc:
        message = str(exc)
        if message.startswith("[correlation]: "):
            message = message[len("[correlation]: "):]
        elif message.startswith("correlation: "):
            message = message[len("correlation: "):]
        raise r.fail("[correlation]", message) from None


def positions(study: Study) -> list[int]:
    """Germ columns of the correlated quantities, in the Cholesky order of study.correlation.names."""
    names = list(study.germ_names)
    return [names.index(n) for n in study.correlation.names]


def correlated_values(study: Study, xi) -> dict[str, np.ndarray]:
    """Physical values (runs,) of the correlated quantities at germ points xi (runs, d)."""
    xi = np.atleast_2d(np.asarray(xi, float))
    x = study.correlation.to_physical(xi[:, positions(study)])
    return {name: x[:, i] for i, name in enumerate(study.correlation.names)}
