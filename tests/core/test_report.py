"""The check-point arrows' exaggeration, shared by the report and the style
QGIS applies to the adjusted points."""

import math

import pytest
from rpcblock.core.products.report import arrow_exaggeration


@pytest.mark.parametrize("span,error", [(20_000.0, 5.0), (20_000.0, 0.3), (1e5, 50.0),
                                        (16_800.0, 2.97), (3_000.0, 0.05)])
def test_the_longest_error_is_drawn_at_about_8_percent_of_the_block(span, error):
    e = arrow_exaggeration(span, error)
    mantissa = e / 10 ** math.floor(math.log10(e))
    assert round(mantissa, 9) in (1.0, 2.0, 5.0)
    # The largest 1-2-5 step not above 8 %: between 3.2 % (one step of 2.5
    # below) and 8 % of the span.
    assert 0.08 / 2.5 * span <= e * error <= 0.08 * span * (1 + 1e-12)


def test_errors_longer_than_the_block_are_drawn_unexaggerated():
    assert arrow_exaggeration(100.0, 1000.0) == 1.0
