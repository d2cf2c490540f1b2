"""Evaluation: the Arti4D protocol (`protocol`), one task per sequence (`task`), engines that run the
tasks locally or on Ray (`engines`), and the report: tables, failure causes, CSV (`report`) and plots
(`plots`). `artistream evaluate` ties them together."""

from streamer.evaluation.protocol import (
    Interaction,
    Outcome,
    align_maps,
    align_world,
    iou_1d,
    match_segments,
    score_sequence,
)
from streamer.evaluation.report import format_summary, summarize

__all__ = ["Interaction", "Outcome", "align_maps", "align_world", "format_summary", "iou_1d", "match_segments",
           "score_sequence", "summarize"]
