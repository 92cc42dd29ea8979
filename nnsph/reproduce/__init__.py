"""`nnsph reproduce`: thesis chapter 5 end to end -> DIR/report.md.

`pipeline` runs the stages (datasets, trainings, evaluations, timings; each skipped when its
outputs exist under the same key), `report` writes the report from their outputs, `scales` says
what runs at which scale.
"""

from nnsph.reproduce.pipeline import reproduce
from nnsph.reproduce.scales import SCALES

__all__ = ["SCALES", "reproduce"]
