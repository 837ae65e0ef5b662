"""curator's built-in detector family: a small RGB-D encoder-decoder (``model``), its post-processing
into instances (``postprocess``), the detector that wraps both (``detector``), training data,
augmentation and loss (``train``), fine-tuning on labeled frames (``finetune``) and the shipped
pre-trained weights (``bundle``)."""
