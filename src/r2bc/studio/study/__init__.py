"""``r2bc study``: a within-subject user study of teaching conditions run with the studio (plan, design,
questionnaires; the paper's future work, section VII)."""
