"""VITaL visuo-tactile pretraining's configuration and model (the training loop: `vital.training.pretrain`)."""
