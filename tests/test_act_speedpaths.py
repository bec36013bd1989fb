"""ACT's fast paths compute the plain model: the functional transformer (batch first, scaled_dot_product_attention,
one product for every decoder layer's memory keys and values, only the CLS row in the CVAE encoder's last layer),
oneDNN linear layers and channels-last ResNets without autograd, and the dropout that draws only the dropped
positions. The reference here is the model written with torch's own modules, as ACT was before them."""

import dataclasses

import pytest
import torch
import torch.nn.functional as F

from vital.models.encoders import ResNet18
from vital.models.policies.act.configuration_act import PROFILES
from vital.models.policies.act.modeling_act import (ACTPolicy, bernoulli_dropout, drop_positions, feature_map_size,
                                                    sine_positions_2d)

SMALL = dict(cameras=("wrist", "front"), image_size=(48, 64), tactile_size=(32, 48), hidden_dim=64,
             feedforward_dim=96, encoder_layers=2, decoder_layers=3, heads=4, horizon=6, dropout=0.0)


def stats():
    z3, o3 = [0.1, 0.2, 0.3], [0.5, 0.6, 0.7]
    z4, o4 = [0.4, 0.0, 0.1, 0.02], [0.1, 0.2, 0.05, 0.01]
    return {"image": {"mean": z3, "std": o3}, "tactile": {"mean": z3, "std": o3}, "state": {"mean": z4, "std": o4},
            "goal": {"mean": z4, "std": o4, "min": z4, "max": o4}, "relative": {"mean": z4, "std": o4}}


def make(modality="visuotactile", **changes):
    torch.manual_seed(0)
    config = dataclasses.replace(PROFILES["cpu"], modality=modality, **{**SMALL, **changes})
    policy = ACTPolicy(config, stats())
    for p in policy.parameters():  # GroupNorm / LayerNorm weights off their init, so that nothing is trivially 1
        p.data.add_(0.05 * torch.randn_like(p))
    return policy


def make_batch(config, b, seed=0):
    g = torch.Generator().manual_seed(seed)
    (h, w), (th, tw) = config.image_size, config.tactile_size
    pad = torch.zeros(b, config.horizon, dtype=torch.bool)
    pad[-1, -2:] = True
    return {"state": torch.rand(b, 4, generator=g), "images": torch.rand(b, len(config.cameras), 3, h, w, generator=g),
            "tactile": torch.rand(b, 3, th, tw, generator=g) * 5, "action": torch.rand(b, config.horizon, 4, generator=g),
            "action_is_pad": pad}


# --- the reference: ACT with torch's modules ---------------------------------------------------

def ref_tokens(policy, features, proj):
    x = proj(features)
    pos = sine_positions_2d(x.shape[-2], x.shape[-1], x.shape[1]).to(x)
    return x.flatten(2).transpose(1, 2) + pos


def ref_decode(policy, batch, latent):
    cfg = policy.config
    state = policy.norm.state(batch["state"])
    first = torch.stack([policy.latent_proj(latent), policy.state_proj(state)], dim=1) + policy.token_embed.weight
    tokens = [first]
    if cfg.uses_vision:
        images = policy.norm.images(batch["images"])
        b, c = images.shape[:2]
        feats = ref_tokens(policy, policy.vision_encoder(images.flatten(0, 1)), policy.image_proj)
        feats = feats.view(b, c, -1, feats.shape[-1]) + policy.camera_embed.weight[None, :, None, :]
        tokens.append(feats.flatten(1, 2))
    if cfg.uses_tactile:
        tokens.append(ref_tokens(policy, policy.tactile_encoder(policy.norm.tactile(batch["tactile"])),
                                 policy.tactile_proj))
    memory = policy.encoder(torch.cat(tokens, dim=1))
    queries = policy.queries.weight[None].expand(len(state), -1, -1)
    return policy.action_head(policy.decoder(queries, memory))


def ref_loss(policy, batch):
    target = policy._target_actions(batch)
    state = policy.norm.state(batch["state"])
    b = len(state)
    vae_in = torch.cat([policy.cls.weight[None].expand(b, -1, -1), policy.vae_state_proj(state)[:, None],
                        policy.vae_action_proj(target)], dim=1) + policy.vae_positions
    pad = torch.cat([torch.zeros(b, 2, dtype=torch.bool), batch["action_is_pad"]], dim=1)
    mu, logvar = policy.vae_out(policy.vae_encoder(vae_in, src_key_padding_mask=pad)[:, 0]).chunk(2, dim=-1)
    latent = mu + torch.randn_like(mu) * torch.exp(0.5 * logvar)
    predicted = ref_decode(policy, batch, latent)
    keep = (~batch["action_is_pad"]).unsqueeze(-1).float()
    l1 = (F.l1_loss(predicted, target, reduction="none") * keep).sum() / (keep.sum() * 4)
    kl = (-0.5 * (1 + logvar - mu.pow(2) - logvar.exp())).sum(dim=-1).mean()
    return l1 + policy.config.kl_weight * kl


def grads(policy, loss):
    policy.zero_grad(set_to_none=True)
    loss.backward()
    return {n: p.grad.clone() for n, p in policy.named_parameters() if p.grad is not None}


def assert_grads_close(fast, slow):
    """Each parameter's gradient to float32 rounding, relative to its largest entry (sums in another order)."""
    for name in slow:
        scale = slow[name].abs().max().item() + 1e-12
        torch.testing.assert_close(fast[name] / scale, slow[name] / scale, rtol=1e-4, atol=1e-4, msg=name)


# --- tests --------------------------------------------------------------------------------------

@pytest.mark.parametrize("modality", ["visuotactile", "vision", "tactile"])
def test_training_loss_and_gradients_match_the_module_reference(modality):
    policy = make(modality)
    policy.train()
    batch = make_batch(policy.config, 3)
    torch.manual_seed(1)
    loss, info = policy(batch)
    fast = grads(policy, loss)
    torch.manual_seed(1)
    reference = ref_loss(policy, batch)
    slow = grads(policy, reference)
    torch.testing.assert_close(loss, reference, rtol=1e-5, atol=1e-5)
    assert fast.keys() == slow.keys() and len(fast) == sum(p.requires_grad for p in policy.parameters())
    assert_grads_close(fast, slow)


def test_frozen_tactile_encoder_trains_the_rest_the_same():
    policy = make()
    policy.tactile_encoder.requires_grad_(False)  # takes the channels-last forward-only path
    policy.train()
    batch = make_batch(policy.config, 2, seed=3)
    torch.manual_seed(2)
    fast = grads(policy, policy(batch)[0])
    torch.manual_seed(2)
    slow = grads(policy, ref_loss(policy, batch))
    assert not any(name.startswith("tactile_encoder.") for name in fast) and fast.keys() == slow.keys()
    assert_grads_close(fast, slow)


@pytest.mark.parametrize("modality", ["visuotactile", "vision", "tactile"])
def test_predict_chunk_matches_the_module_reference(modality):
    policy = make(modality, dropout=0.1)  # eval: dropout must not act
    batch = make_batch(policy.config, 2, seed=4)
    for prepare in (lambda p: p.eval(), lambda p: p.for_inference()):
        prepare(policy)
        fast = policy.predict_chunk(batch)
        with torch.no_grad():
            relative = ref_decode(policy, batch, torch.zeros(2, policy.config.latent_dim))
        reference = relative * policy.norm.relative_std + policy.norm.relative_mean
        reference[..., :3] += batch["state"][:, None, :3]
        torch.testing.assert_close(fast, reference, rtol=1e-5, atol=1e-5)
        one = policy.predict_chunk({k: v[:1] for k, v in batch.items()})  # a batch of one, as in deployment
        torch.testing.assert_close(one, fast[:1], rtol=1e-5, atol=1e-5)


def test_state_dict_names_are_torch_modules_and_position_tables_are_buffers_that_move():
    policy = make()
    names = set(policy.state_dict())
    assert "encoder.layers.0.self_attn.in_proj_weight" in names and "decoder.layers.2.multihead_attn.out_proj.bias" in names
    assert not any("positions" in n for n in names)  # the sine tables are not saved: old checkpoints load
    assert policy.image_positions.shape == (4, 64) and policy.tactile_positions.shape == (1 * 2, 64)
    double = make().double()
    assert double.image_positions.dtype == torch.float64
    batch = {k: (v.double() if v.is_floating_point() else v) for k, v in make_batch(double.config, 2).items()}
    double.eval()
    assert double.predict_chunk(batch).dtype == torch.float64
    loss, _ = double.train()(batch)
    assert loss.dtype == torch.float64


@pytest.mark.parametrize("size", [(48, 64), (96, 128), (240, 320), (32, 48), (50, 70)])
def test_feature_map_size_is_the_encoders(size):
    with torch.no_grad():
        assert ResNet18()(torch.zeros(1, 3, *size)).shape[-2:] == feature_map_size(*size)


def test_an_image_of_another_size_than_configured_still_gets_its_positions():
    policy = make().eval()
    batch = make_batch(policy.config, 1)
    batch["images"] = torch.rand(1, 2, 3, 96, 128)
    with torch.no_grad():
        reference = ref_decode(policy, batch, torch.zeros(1, policy.config.latent_dim))
    torch.testing.assert_close(policy._decode(batch, torch.zeros(1, policy.config.latent_dim)), reference,
                               rtol=1e-5, atol=1e-5)


def test_resnet_forward_only_channels_last_equals_the_training_layout():
    torch.manual_seed(0)
    encoder = ResNet18()
    x = torch.rand(3, 3, 48, 64)
    with torch.no_grad():
        fast = encoder(x)
    assert fast.is_contiguous(memory_format=torch.channels_last)
    slow = encoder(x)  # grad enabled: the default layout
    assert slow.requires_grad and slow.is_contiguous()
    torch.testing.assert_close(fast, slow.detach(), rtol=1e-5, atol=1e-5)


def test_bernoulli_dropout_draws_the_dropout_distribution():
    torch.manual_seed(0)
    for p in (0.025, 0.1, 0.3):
        x = torch.rand(64, 1000) + 0.5
        out = bernoulli_dropout(x, p)
        dropped = out == 0
        rate = dropped.float().mean().item()
        assert abs(rate - p) < 5 * (p * (1 - p) / x.numel()) ** 0.5
        torch.testing.assert_close(out[~dropped], x[~dropped] / (1 - p))
    # every position equally likely, independently of its neighbour
    counts, pairs, n, p, rounds = torch.zeros(300), 0, 300, 0.2, 4000
    for _ in range(rounds):
        mask = torch.zeros(n)
        mask[drop_positions(n, p)] = 1
        counts += mask
        pairs += (mask[1:] * mask[:-1]).sum().item()
    chi2 = ((counts - rounds * p) ** 2 / (rounds * p * (1 - p))).sum().item()
    assert abs(chi2 - n) < 6 * (2 * n) ** 0.5
    assert abs(pairs / (rounds * (n - 1)) - p * p) < 0.004
    positions = drop_positions(10, 0.3)
    assert positions.dtype == torch.int64 and (positions.diff() > 0).all() and (positions < 10).all()


def test_bernoulli_dropout_gradient_is_the_mask():
    torch.manual_seed(0)
    x = torch.rand(50, 200, requires_grad=True)
    out = bernoulli_dropout(x, 0.1)
    out.sum().backward()
    torch.testing.assert_close(x.grad, (out != 0).float() / 0.9)
