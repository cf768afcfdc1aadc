"""Plans that run trainings (``experiments.sweep``): the ablations and named variants
(``ablation``), stage-1 losses (``losses``) and capacity at equal wall time (``capacity``)."""
