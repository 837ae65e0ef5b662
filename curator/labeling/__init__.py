"""Labels for chosen frames and the round trip through annotators.

- ``frames``: frame keys, the file names exports give frames, streaming chosen frames;
- ``oracle``: ground-truth labels from the simulator's instance ids (the ``label`` stage);
- ``polygons``: exact mask <-> COCO polygon conversion (pixel-edge outlines, holes kept);
- ``coco``: the export folder (COCO instances, COCO results and Label Studio pre-annotations);
- ``coco_import``: validating and importing a COCO file returned by annotators.
"""
