import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats as st

from r2bc.stats import mean_ci, probability_of_improvement, summarize, welch_greater


def test_mean_ci_is_the_student_t_interval():
    x = [0.1, 0.4, 0.35, 0.8]
    mean, half = mean_ci(x, 0.99)
    assert mean == pytest.approx(np.mean(x))
    assert half == pytest.approx(st.t.ppf(0.995, 3) * np.std(x, ddof=1) / 2)
    assert math.isnan(mean_ci([1.0])[1])


def test_probability_of_improvement_and_welch():
    assert probability_of_improvement([2, 3], [0, 1]) == 1.0
    assert probability_of_improvement([1, 1], [1, 1]) == 0.5
    t, p = welch_greater([1.0, 1.1, 0.9, 1.2], [0.0, 0.1, -0.1, 0.05])
    assert t > 0 and p < 0.01
    assert welch_greater([1.0, 1.1, 0.9, 1.2], [0.0, 0.1, -0.1, 0.05])[1] == pytest.approx(
        st.ttest_ind([1.0, 1.1, 0.9, 1.2], [0.0, 0.1, -0.1, 0.05], equal_var=False, alternative="greater").pvalue)


def test_summarize_groups_over_seeds():
    df = pd.DataFrame({"task": "t", "method": "m", "demos": [3, 3, 6, 6], "eval_point": [3, 3, 6, 6],
                       "labelled_steps": 1,
                       "normalized_score": [0.1, 0.3, 0.5, 0.7]})
    s = summarize(df)
    assert s["mean"].tolist() == pytest.approx([0.2, 0.6]) and s["n_seeds"].tolist() == [2, 2]
