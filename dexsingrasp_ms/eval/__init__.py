"""Evaluation of policies on the DexSinGrasp tasks: seeded SR / AS (:func:`evaluate`,
:func:`evaluate_task`), policy specs (:func:`make_policy`: ``scripted``, ``topdown``, ``zero``,
``ckpt:PATH``, ``multistage:SING.pt,GRASP.pt``) and the paper's tables and a bar plot
(:func:`write_reports`). The command line is ``scripts/evaluate.py``.
"""

from dexsingrasp_ms.eval.report import (  # noqa: F401
    bar_plot,
    csv_table,
    load_runs,
    markdown_table,
    write_json,
    write_reports,
    write_text,
)
from dexsingrasp_ms.eval.runner import (  # noqa: F401
    ALL_TASKS,
    DEFAULT_TASKS,
    EvalConfig,
    evaluate,
    evaluate_task,
    normalize_task,
    task_unavailable,
)
from dexsingrasp_ms.policies.specs import PolicySpecError, ZeroPolicy, make_policy, policy_label  # noqa: F401
