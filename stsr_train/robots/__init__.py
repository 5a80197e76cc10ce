"""The bridge to the robots: per-type policies, ONNX export, reports on recorded bags, forward-model retraining."""
