"""Learning from bags: VITaL pretraining (`pretrain`) and policy training (`train`, with the policy
checkpoint files), on a device (`device`), under torchrun (`distributed`), with batches from a
loader (`loader`) and weight averaging (`ema`). Imports vital.models and below."""
