"""Names of the rows, subsets and sets in evaluate's ``summary.json``, shared by its writer and readers.

The trajectory results nest as ``summary["trajectory"][row][set][subset]``:

- a row is what produced the plans: the model, the model through the safety filter
  (screening against its LiDAR, or, privileged, against the true scene), the model
  trained on future LiDAR (the paper's protocol, when it was trained), the blind
  baseline, or the expert replayed through the evaluator (a check of the evaluator itself),
  each executed as a robot executes it, with no ground-truth length; a row named
  ``<row>_masked`` is the same plans under the paper's protocol, executed for the
  expert's number of valid steps (the mask);
- a set is one of the evaluated datasets;
- a subset is the metrics over all samples, over the word-only or the
  perception-dependent categories, or per category (a mapping by category name).

The closed-loop results (``summary["closed_loop"][row][subset]``) add a row: the
model's open-loop plans on the same samples.
"""

from zstl.schema.keys import ZS_INSTRUCTIONS, ZS_LAYOUTS, ZS_VAL, ZS_VALUES  # noqa: F401  (the generated sets, named with the schema)

ZERO_SHOT_SETS = (ZS_INSTRUCTIONS, ZS_LAYOUTS, ZS_VALUES, ZS_VAL)  # zs_val is for choosing language changes


MODEL = "model"
FUTURE_MODEL = "future_model"
BLIND = "blind"
EXPERT = "expert"
MODEL_OPEN_LOOP = "model_open_loop"
MODEL_SAFETY = "model_safety"  # the model's plans through the LiDAR-only safety filter
MODEL_ORACLE = "model_oracle"  # the same filter screening against the true scene: privileged
ROWS = (MODEL, MODEL_SAFETY, MODEL_ORACLE, FUTURE_MODEL, BLIND, EXPERT)  # also the order of the report's tables
SAFETY_ROWS = (MODEL_SAFETY, MODEL_ORACLE)
MASKED_SUFFIX = "_masked"  # a row under the paper's protocol: executed for the expert's number of steps
CI95 = "_ci95"  # a rate's 95% interval, [low, high] in percent: ``pose_success_pct_ci95``


def masked(row: str) -> str:
    """The name of ``row`` under the paper's masked protocol (``model`` -> ``model_masked``)."""
    return row + MASKED_SUFFIX


MASKED_ROWS = tuple(masked(r) for r in (MODEL, FUTURE_MODEL, BLIND, EXPERT))

OVERALL = "overall"
WORD = "word"
PERCEPTION = "perception"
PER_CATEGORY = "per_category"

VAL = "val"
TEST = "test"
