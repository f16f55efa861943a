"""The evaluation protocol and ``ppmc-eval``, which runs it over test cases x maps x trials.

* ``protocol``: what an evaluation is: the paper's test cases, one trial, its summary per
  (case, map), the env settings trials run with, and the spec of a whole evaluation.
* ``trials``: loading a policy of any MODEL form and running a spec's trials on all cores.
* ``journal``: ``trials.jsonl``, each trial appended as it ends, so that an interrupted
  evaluation resumes.
* ``report``: ``results.json``, ``table.md`` (the paper's Table II) and the figures.
* ``plots``: the drawing the figures share with ``ppmc-demo``.
* ``cli``: the ``ppmc-eval`` command line.
"""
