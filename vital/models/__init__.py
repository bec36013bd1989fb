"""What is learnt: the ResNet-18 encoders (`encoders`), one normalisation for pretraining and
policies (`normalisation`), VITaL pretraining's configuration and model (`pretraining`), ACT and
Diffusion Policy behind one `Policy` interface (`policies`), and the configuration dataclasses'
overrides and files (`config`). Imports vital.data."""
