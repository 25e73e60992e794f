"""Surrogate data pipeline and training: lazy windows, noise, overfitting, pushforward."""
import math

import pytest
import torch
from lightning.pytorch import Trainer, seed_everything

from surrogate.data import SurrogateDataModule, add_random_walk_noise, collate_windows
from surrogate.errors import SurrogateError
from surrogate.module import SurrogateModule
from surrogate.synthetic import make_synthetic_dataset

TINY = dict(latent_size=32, hidden_size=32, num_layers=2, mlp_layers=1, type_embedding_size=4)




@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory):
    return make_synthetic_dataset(tmp_path_factory.mktemp("tiny"), n_train=1, n_valid=1,
                                  n_test=1, n_frames=12)


def test_windows_are_read_lazily_and_collated(tiny_root):
    dm = SurrogateDataModule(str(tiny_root), history=3, pushforward_steps=2, noise_std=0.0)
    dm.setup("fit")
    assert len(dm.train_set) == 12 - (3 + 1 + 3) + 1
    item = dm.train_set[0]
    n = item["position"].shape[0]
    assert item["position"].shape == (n, 7, 2) and item["alpha"].shape == (n, 7, 2)
    b = collate_windows([dm.train_set[0], dm.train_set[1]])
    assert b["position"].shape[0] == 2 * n and b["params"].shape == (2, 10)
    assert b["batch"].max() == 1
    info = dm.dataset_info
    assert info["dim"] == 2 and info["num_phases"] == 2 and info["history"] == 3
    assert info["stats"]["alpha_rate_std"] > 0


def test_random_walk_noise_statistics():
    n, hist, d = 20000, 5, 2
    batch = {"position": torch.zeros(n, hist + 3, d),
             "alpha": torch.full((n, hist + 3, 2), 0.5),
             "particle_type": torch.cat([torch.zeros(n - 10, dtype=torch.long),
                                         torch.ones(10, dtype=torch.long)])}
    out = add_random_walk_noise(batch, hist, 1e-3)
    x = out["position"]
    last_vel = x[: n - 10, hist] - x[: n - 10, hist - 1]
    assert math.isclose(float(last_vel.std()), 1e-3, rel_tol=0.05)
    assert (x[n - 10:] == 0).all()                            # kinematic particles exact
    torch.testing.assert_close(x[:, hist + 1], x[:, hist])    # targets carry the last noise
    torch.testing.assert_close(x[:, hist + 2], x[:, hist])


def _mean_loss(module, dm):
    module.eval()
    with torch.no_grad():
        losses = [module.one_step_loss(collate_windows([dm.train_set[i]]))[0]
                  for i in range(len(dm.train_set))]
    module.train()
    return float(torch.stack(losses).mean())


def test_overfits_tiny_dataset(tiny_root):
    seed_everything(0)
    dm = SurrogateDataModule(str(tiny_root), history=3, batch_size=2, noise_std=0.0)
    dm.setup("fit")
    module = SurrogateModule(dataset_info=dm.dataset_info, lr=3e-3, lr_final=3e-4,
                             lr_decay_steps=400, **TINY)
    before = _mean_loss(module, dm)
    trainer = Trainer(max_steps=400, enable_progress_bar=False, logger=False,
                      enable_checkpointing=False, limit_val_batches=0, accelerator="cpu",
                      enable_model_summary=False)
    trainer.fit(module, datamodule=dm)
    after = _mean_loss(module, dm)
    assert after < before / 10, (before, after)


def test_pushforward_and_setup_hook(tiny_root):
    seed_everything(0)
    dm = SurrogateDataModule(str(tiny_root), history=3, pushforward_steps=2, batch_size=2)
    module = SurrogateModule(dataset_info=None, pushforward_probs=[1, 1, 1], **TINY)
    trainer = Trainer(max_steps=6, enable_progress_bar=False, logger=False,
                      enable_checkpointing=False, limit_val_batches=1, val_check_interval=3,
                      check_val_every_n_epoch=None, accelerator="cpu", enable_model_summary=False)
    trainer.fit(module, datamodule=dm)      # model built at setup from the datamodule
    assert module.model is not None and module.hparams["dataset_info"]["history"] == 3
    assert "val/rollout_mse" in trainer.callback_metrics
    assert torch.isfinite(trainer.callback_metrics["val/rollout_mse"])


def test_empty_split_is_an_error(tmp_path):
    root = make_synthetic_dataset(tmp_path / "d", n_train=1, n_valid=0, n_test=1, n_frames=8)
    dm = SurrogateDataModule(str(root), history=3)
    with pytest.raises(SurrogateError, match="valid"):
        dm.setup("fit")


def test_not_a_dataset_is_an_error(tmp_path):
    with pytest.raises(SurrogateError, match="not a dataset"):
        SurrogateDataModule(str(tmp_path))


def test_mirror_windows_flips_whole_windows_along_the_axis():
    from surrogate.data import mirror_windows

    g = torch.Generator().manual_seed(0)
    S, n = 64, 5
    pos = torch.rand(S * n, 4, 2, generator=g) + 1.0
    batch = {"position": pos, "batch": torch.arange(S).repeat_interleave(n), "params": torch.zeros(S, 3)}
    out = mirror_windows(batch, [0], generator=torch.Generator().manual_seed(1))
    x = out["position"].view(S, n, 4, 2)
    flipped = (x[..., 0] < 0).view(S, -1)
    assert (flipped.all(1) | (~flipped).all(1)).all()          # a window flips as a whole, walls too
    assert 10 < int(flipped.all(1).sum()) < 54                 # about half of them
    torch.testing.assert_close(x[..., 0].abs(), pos.view(S, n, 4, 2)[..., 0])
    torch.testing.assert_close(x[..., 1], pos.view(S, n, 4, 2)[..., 1])   # the other axis untouched


def test_alpha_noise_is_calibrated_from_the_alpha_rate(tiny_root):
    dm = SurrogateDataModule(str(tiny_root), history=3, alpha_noise_scale=0.5)
    assert dm.alpha_noise_std == pytest.approx(0.5 * dm.dataset_info["stats"]["alpha_rate_std"])
    assert SurrogateDataModule(str(tiny_root), history=3).alpha_noise_std == 0.0
    assert SurrogateDataModule(str(tiny_root), history=3, alpha_noise_std=0.01).alpha_noise_std == 0.01
    with pytest.raises(SurrogateError, match="mirror_axes"):
        SurrogateDataModule(str(tiny_root), history=3, mirror_axes=[2])
