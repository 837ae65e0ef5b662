"""Evaluation: AP50 bbox and segm with pycocotools (``ap``), bootstrap intervals and paired
differences over resampled episodes or frames (``intervals``), and label curves over budgets and
seeds (``curves``)."""
