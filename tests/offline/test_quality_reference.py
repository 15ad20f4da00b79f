"""The quality check's reference: only a fresh solve whose claim its certificate confirms."""

import numpy as np
import pytest

from offline.precompute.grow import QualityCheck
from offline.solution import Solution


def _solution(status: str, worst_case: float) -> Solution:
    return Solution(solver="mcp", x0=np.zeros(2), t=np.linspace(0, 1, 3), x=[np.zeros((3, 2))], u=np.zeros((3, 1)),
                    w=np.zeros((3, 1)), theta=np.zeros((3, 0)), cost=0.5, worst_case_cost=worst_case, status=status)


@pytest.mark.parametrize("status, expected", [("certified", 0.7), ("optimal", 0.7),
                                              ("not_certified", np.nan), ("failed", np.nan)])
def test_reference_is_the_worst_case_of_a_confirmed_fresh_solve_only(status, expected):
    np.testing.assert_equal(QualityCheck.reference(_solution(status, 0.7)), expected)
