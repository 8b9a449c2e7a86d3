"""Item layouts and encodings: fields -> item vectors (bits or numbers) and an address selection.

See docs/encoding.md for every encoding, the sum-code quantisation and the measured
undesirable-transition counts.
"""

from sdmtool.encoding.codec import ENCODINGS, Codec, make_codec
from sdmtool.encoding.codes import optimised_table
from sdmtool.encoding.layout import (
    Field,
    Layout,
    layout_from_spec,
    manipulation_layout,
    navigation_layout,
    with_overrides,
)
from sdmtool.encoding.transitions import (
    code_table,
    field_transitions,
    hamming_matrix,
    table_one,
    undesirable_transitions,
    vector_distance_matrix,
)

__all__ = [
    "ENCODINGS",
    "Codec",
    "Field",
    "Layout",
    "code_table",
    "field_transitions",
    "hamming_matrix",
    "layout_from_spec",
    "make_codec",
    "manipulation_layout",
    "navigation_layout",
    "optimised_table",
    "table_one",
    "undesirable_transitions",
    "vector_distance_matrix",
    "with_overrides",
]
