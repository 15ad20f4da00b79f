"""Model building: robot models from Pinocchio (:mod:`~offline.models.robot`), the
uncertainty augmentations (:mod:`~offline.models.augment`) and checked multi-model sets
(:mod:`~offline.models.multi_model`), thesis §5.4 and chapter 6."""
