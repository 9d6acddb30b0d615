"""The offline study: experiments into run folders, sweeps of the paper's protocol, statistics, figures and the
reproduction report (its statistics: r2bc.stats).

    run.py      one experiment (methods x training seeds on one task) into a run folder that resumes after a kill
    table.py    the printed table of a run and its one-line conclusion
    sweep.py    tasks x methods x seeds x budgets on the local engine or on Ray (ray_engine.py)
    heldout.py  the final policies on 200 held-out episodes beside the paper's 50
    curves.py   learning curves under a turn rule or several teachers, and their paired comparisons
    covariate.py  the covariate shift of every method of a sweep folder, beside its loss gap
    plots.py    the figures
    report.py   the claim-by-claim reproduction report; experts.py: the experts' table
    score.py    ``r2bc eval``: a session's or a policy file's score on the evaluation episodes
"""
