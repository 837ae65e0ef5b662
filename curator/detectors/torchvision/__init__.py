"""torchvision's Faster / Mask R-CNN as a curator detector: the adapter that maps its COCO classes
onto curator's categories (``adapter``) and torchvision's fine-tuning recipe (``finetune``)."""
