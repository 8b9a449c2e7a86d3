"""Activation designs of the SDM family: which hard locations a cue fires.

- ``hamming``: Kanerva's design (1988). A location has a full address; it fires when the cue's
  address lies within the radius (Hamming distance).
- ``selected-coordinates``: Jaeckel's alternative design (RIACS TR 89.28, 1989; US patent
  5,113,507). A location has ``k`` selected coordinates with an assigned 0/1 value each; it fires
  when the cue matches all of them. Its distance is the number of selected coordinates the cue
  mismatches, so radius 0 is Jaeckel's rule and a larger radius relaxes it.
- ``hyperplane``: Jaeckel's hyperplane design (RIACS TR 89.30, 1989), meant for sparse addresses
  (few ones). A location has ``k`` selected coordinates, all with value 1; it fires when the cue
  has a 1 at each of them. Its distance is the number of its coordinates where the cue has a 0.
- ``karlsson``: Karlsson's modification of Jaeckel's design (R. Karlsson, "A fast activation
  mechanism for the Kanerva SDM memory", RWC Symposium, 1995). We have not found that paper; a
  comparison of the designs (Kristoferson, SICS, 1995) says only that in Karlsson's design the
  random objects are "the masks", not the hard locations. Our reading, which is our choice: each
  random mask of ``k`` coordinates carries all 2^k value patterns as locations, so a cue fires
  exactly one location per mask (the one its own bits on the mask name: found by indexing, hence
  "fast") and every cue fires the same number. Its distance is Jaeckel's. Its locations are
  fixed by the masks, so it takes uniform placement only, with a multiple of 2^k locations.

The Jaeckel and Karlsson designs are stored as packed uint64 words: a mask of the selected coordinates and
their values (the hyperplane's values are its mask), so the distance of one location is
``popcount((cue ^ values) & mask)`` and one scan kernel serves both (``activation_kernels``).
The designs compare bits, so they need bits or counters storage; docs/memory.md, "The SDM family".
"""

from __future__ import annotations

import math

import numpy as np

from sdmtool.paper.reference import DEFAULT_K

DESIGNS = ("hamming", "selected-coordinates", "hyperplane", "karlsson")
MASKED = ("selected-coordinates", "hyperplane", "karlsson")
KARLSSON_MAX_K = 20  # 2^k locations per mask: a million at most


def design_problem(design: str, k: int | None, storage: str, address_width: int,
                   placement: str = "uniform", n_locations: int | None = None) -> str | None:
    """One sentence saying why the design cannot be used so, or None when it can."""
    if design not in DESIGNS:
        return f"memory activation must be one of {DESIGNS}, got {design!r}."
    if design == "hamming":
        if k is not None:
            return f"memory activation_k applies to {', '.join(map(repr, MASKED))} only, got {k!r} with 'hamming'."
        return None
    if storage == "numbers":
        return (f"memory activation {design!r} matches address bits, but numbers storage "
                f"(arithmetic mode) has no bits to match: expected 'hamming'.")
    k = DEFAULT_K[design] if k is None else k
    if not isinstance(k, int | np.integer) or not 1 <= k <= address_width:
        return f"memory activation_k must be an integer in [1, {address_width}] (the address bits), got {k!r}."
    if design == "karlsson":
        return karlsson_problem(int(k), placement, n_locations)
    return None


def karlsson_problem(k: int, placement: str, n_locations: int | None,
                     subject: str = "memory activation 'karlsson'") -> str | None:
    """Why Karlsson's design cannot be laid out so, or None: its masks fix its locations. The one
    check, for the memory and for the recipe model (`subject` names the design as each says it)."""
    if k > KARLSSON_MAX_K:
        return (f"{subject} has {power_of_two(k)} locations per mask: expected "
                f"activation_k <= {KARLSSON_MAX_K} ({power_of_two(KARLSSON_MAX_K)} locations), got {k}.")
    if placement != "uniform":
        return (f"{subject} fixes its locations by its random masks (every "
                f"value of each mask): expected placement 'uniform', got {placement!r}.")
    if n_locations is not None and (n_locations < 2 ** k or n_locations % 2 ** k):
        return (f"{subject} has {power_of_two(k)} locations per mask: expected "
                f"n_locations a positive multiple of {2 ** k}, got {n_locations}.")
    return None


def power_of_two(k: int) -> str:
    """2^k for a message: in full up to 2^KARLSSON_MAX_K ("2^10 = 1024"), else rounded ("2^40
    (about 1.1e12)"), never a number of dozens of digits."""
    if k <= KARLSSON_MAX_K:
        return f"2^{k} = {2 ** k}"
    exponent, fraction = divmod(k * math.log10(2), 1)  # no float 2^k: it overflows past 2^1023
    mantissa = round(10 ** fraction, 1)
    if mantissa >= 10:
        mantissa, exponent = mantissa / 10, exponent + 1
    return f"2^{k} (about {mantissa:.1f}e{int(exponent)})"


def resolved_k(design: str, k: int | None) -> int | None:
    """The number of selected coordinates in use: the given one or the design's default."""
    if design == "hamming":
        return None
    return DEFAULT_K[design] if k is None else int(k)


def _pack(bits: np.ndarray, words: int) -> np.ndarray:
    """(n, width) 0/1 -> (n, words) uint64, little-endian bit order, zero pad bits."""
    packed = np.packbits(bits, axis=1, bitorder="little")
    padded = np.zeros((bits.shape[0], words * 8), dtype=np.uint8)
    padded[:, : packed.shape[1]] = packed
    return padded.view(np.uint64)


def _choose(rng: np.random.Generator, n: int, width: int, k: int) -> np.ndarray:
    """(n, k) distinct coordinates per row, uniform over [0, width).

    Rows are drawn with replacement and the few rows with a repeat drawn again (k is small
    against the width), so no (n, width) array is ever made."""
    if 2 * k > width:  # dense: a permutation per row
        return np.stack([rng.permutation(width)[:k] for _ in range(n)]) if n else np.empty((0, k), np.int64)
    out = rng.integers(0, width, size=(n, k))
    while True:
        ordered = np.sort(out, axis=1)
        bad = np.flatnonzero((np.diff(ordered, axis=1) == 0).any(axis=1))
        if bad.size == 0:
            return out
        out[bad] = rng.integers(0, width, size=(bad.size, k))


def _set_bits(n: int, words: int, rows: np.ndarray, coords: np.ndarray) -> np.ndarray:
    """(n, words) uint64 with bit ``coords`` of row ``rows`` set (packed directly: an unpacked
    (n, width) byte array would be 64x the size)."""
    out = np.zeros((n, words), dtype=np.uint64)
    np.bitwise_or.at(out, (rows, coords >> 6), np.left_shift(np.uint64(1), (coords & 63).astype(np.uint64)))
    return out


def uniform_masks(rng: np.random.Generator, design: str, n: int, width: int,
                  k: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` locations placed at random (Jaeckel's designs' counterpart of Kanerva's uniform
    addresses): (values, masks), each (n, words) uint64. The coordinates are uniform without
    replacement; selected coordinates get fair random values, the hyperplane's are all 1;
    Karlsson's come in groups of 2^k that share one mask (:func:`mask_groups`)."""
    if design == "karlsson":
        return mask_groups(rng, n, width, k)
    words = (width + 63) // 64
    coords = _choose(rng, n, width, k).astype(np.int64)
    rows = np.repeat(np.arange(n), k)
    masks = _set_bits(n, words, rows, coords.ravel())
    if design == "hyperplane":
        return masks.copy(), masks
    valued = rng.integers(0, 2, size=(n, k), dtype=np.uint8).ravel() == 1
    return _set_bits(n, words, rows[valued], coords.ravel()[valued]), masks


def mask_groups(rng: np.random.Generator, n: int, width: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Karlsson's layout: n / 2^k random masks of k distinct coordinates, each with all 2^k value
    patterns. Location ``g * 2^k + v`` has mask g and, at the mask's i-th lowest coordinate, bit i
    of v: a cue fires, in each group, the location its bits on the mask spell."""
    per_mask = 2 ** k
    words = (width + 63) // 64
    coords = np.sort(_choose(rng, n // per_mask, width, k).astype(np.int64), axis=1)
    coords = np.repeat(coords, per_mask, axis=0)
    rows = np.repeat(np.arange(n), k)
    masks = _set_bits(n, words, rows, coords.ravel())
    pattern = np.arange(n) % per_mask
    valued = ((pattern[:, None] >> np.arange(k)) & 1).astype(bool).ravel()
    return _set_bits(n, words, rows[valued], coords.ravel()[valued]), masks


def neighbour_masks(rng: np.random.Generator, design: str, address: np.ndarray, count: int,
                    k: int, spread: int) -> tuple[np.ndarray, np.ndarray]:
    """``count`` new locations for Randomised Reallocation, each at distance ``spread`` (in the
    design's own metric, at most k) from the 0/1 ``address``: (values, masks) packed.

    Selected coordinates: k random coordinates valued as the address, ``spread`` of them flipped.
    Hyperplane: k coordinates among the address's ones (``spread`` of them, or more when the
    address has fewer than k ones, among its zeros), so the address fires it when spread is 0.
    """
    width = address.shape[0]
    words = (width + 63) // 64
    spread = min(int(spread), k)
    ones, zeros = np.flatnonzero(address == 1), np.flatnonzero(address == 0)
    mask_bits = np.zeros((count, width), dtype=np.uint8)
    value_bits = np.zeros((count, width), dtype=np.uint8)
    for row in range(count):
        if design == "hyperplane":
            n_off = max(spread, k - ones.size)
            picked = np.concatenate([rng.choice(ones, size=k - n_off, replace=False),
                                     rng.choice(zeros, size=min(n_off, zeros.size), replace=False)])
            mask_bits[row, picked] = 1
            value_bits[row, picked] = 1
        else:
            picked = rng.choice(width, size=k, replace=False)
            mask_bits[row, picked] = 1
            values = address[picked].copy()
            values[:spread] ^= 1  # the choice is random, so its first entries are a random subset
            value_bits[row, picked] = values
    return _pack(value_bits, words), _pack(mask_bits, words)


# ----------------------------------------------------------------------------- theory

def _log_binom(n: int, k: np.ndarray) -> np.ndarray:
    k = np.asarray(k, dtype=np.float64)
    return (math.lgamma(n + 1) - np.vectorize(math.lgamma)(k + 1)
            - np.vectorize(math.lgamma)(n - k + 1))


def hamming_probability(width: int, radius: float) -> float:
    """Kanerva: P(a uniform random address lies within ``radius`` of a cue) =
    P(Binomial(width, 1/2) <= radius)."""
    r = math.floor(radius)
    if r < 0:
        return 0.0
    if r >= width:
        return 1.0
    j = np.arange(r + 1)
    logs = _log_binom(width, j) - width * math.log(2.0)
    top = logs.max()
    return float(min(1.0, math.exp(top) * np.exp(logs - top).sum()))


def _patterns_within(k: int, radius: float) -> int:
    """How many of the 2^k patterns of k bits lie within ``radius`` of a given one: sum_(j<=r) C(k, j)."""
    r = min(math.floor(radius), k)
    return sum(math.comb(k, j) for j in range(max(r, -1) + 1))


def selected_probability(k: int, radius: float) -> float:
    """Jaeckel's selected coordinates: a location with k random coordinates and fair random
    values mismatches a cue at Binomial(k, 1/2) of them: P(<= radius); 2^-k at radius 0."""
    return float(_patterns_within(k, radius) / 2.0 ** k)


def karlsson_activated(k: int, radius: float, masks: int) -> int:
    """Karlsson's design: the locations a cue fires, the same for every cue: in each of the
    ``masks`` groups, the patterns within ``radius`` of the cue's own, sum_(j<=r) C(k, j)."""
    return masks * _patterns_within(k, radius)


def hyperplane_probability(width: int, ones: int, k: int, radius: float) -> float:
    """Jaeckel's hyperplane design: for a cue with ``ones`` ones among ``width`` bits, a location
    with k uniform distinct coordinates meets j of the cue's zeros with the hypergeometric
    probability C(width - ones, j) C(ones, k - j) / C(width, k): P(j <= radius);
    C(ones, k) / C(width, k) at radius 0 (about (ones / width)^k)."""
    r = min(math.floor(radius), k)
    total = math.comb(width, k)
    return float(sum(math.comb(width - ones, j) * math.comb(ones, k - j)
                     for j in range(max(r, -1) + 1)) / total)
