"""annfw models: model files, plant simulators, training and identification."""
