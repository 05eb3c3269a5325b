"""How far a model's likelihoods can be trusted: Platt calibration and the thresholds (``calibration``), the
conformal candidate sets (``conformal``), and the checks that a split behaves like the calibration split
(``shift``)."""
