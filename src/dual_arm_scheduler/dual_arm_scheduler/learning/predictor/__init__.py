"""The learned cost predictor: motion-planner labels, the MLP, training, evaluation, batched inference.

Entry points: `labels.main` (dual-arm-labels), `train.main` (dual-arm-train-predictor),
`report.main` (dual-arm-predictor-report); the inference API is `inference.CostPredictor`,
`inference.TaskGeometry` and `inference.PredictedCostModel`.
"""
