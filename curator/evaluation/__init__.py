"""Evaluation: AP50 bbox and segm with pycocotools (``ap``), bootstrap intervals and paired
differences over resampled episodes or frames (``intervals``), the evaluate stage's Table I
(``table``), the benchmark report over seeds (``report``) and label curves over budgets and seeds
with their report (``curves``, ``curves_report``)."""
