"""``loopclosure train ...``: fit the learned descriptors' weights (DIP-VAE, NetVLAD centres and PCA)."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from loopclosure.cli import HELP_SETTINGS

train_app = typer.Typer(no_args_is_help=True, help="Train the learned global descriptors' weights.", **HELP_SETTINGS)


@train_app.command("dipvae")
def train_dipvae(
    images: List[Path] = typer.Option(..., "--images", help="a folder of training images; repeat for more"),
    out: Path = typer.Option(..., "--out", "-o", help="weights file to write (.pt); a .json recipe goes beside it"),
    size: int = typer.Option(64, help="square input side: 64 (dipvae-r64) or 128 (dipvae-r128)"),
    epochs: int = typer.Option(10, min=1, help="passes over the training images"),
    batch_size: int = typer.Option(64, min=2, help="images per training step"),
    lr: float = typer.Option(1e-3, min=0, help="Adam learning rate"),
    latent: int = typer.Option(128, min=1, help="embedding length"),
    lambda_od: float = typer.Option(10.0, help="DIP weight of the off-diagonal covariance entries"),
    lambda_d: float = typer.Option(100.0, help="DIP weight of the diagonal covariance entries"),
    beta: float = typer.Option(1.0, help="weight of the KL term"),
    seed: int = typer.Option(0, help="seed of the initial weights, the shuffling and the augmentation"),
    max_per_folder: int = typer.Option(0, min=0, help="use an even subsample of at most this many images per folder"),
    equalize: bool = typer.Option(True, help="equalise each image's luminance histogram first (exposure-invariant)"),
    calibration_step: int = typer.Option(1, min=1, help="default t_nn: the median distance between images this "
                                         "many apart in each folder (after --max-per-folder); 10: 1 s at 10 Hz"),
    checkpoint: Optional[Path] = typer.Option(None, help="checkpoint file [default: OUT with suffix .ckpt]"),
    resume: bool = typer.Option(True, help="continue from the checkpoint's last finished epoch"),
    device: Optional[str] = typer.Option(None, help="torch device [default: cuda when present, else cpu]"),
) -> None:
    """Train a DIP-VAE encoder.

    Seeded and resumable; calibrates the encoder's default new-location threshold (t_nn) at the end.
    """
    from loopclosure.cli import check_images, console, progress_bar
    from loopclosure.errors import ConfigError
    from loopclosure_plugins.descriptors.learned.dipvae_train import TrainConfig, load_training_set, train

    if size < 32 or size & (size - 1):
        raise ConfigError(f"--size must be a power of two >= 32, got {size}")
    check_images(*images)
    config = TrainConfig(images=[str(p) for p in images], size=size, latent=latent, epochs=epochs,
                         batch_size=batch_size, lr=lr, lambda_od=lambda_od, lambda_d=lambda_d, beta=beta,
                         seed=seed, max_images_per_folder=max_per_folder, equalize=equalize,
                         calibration_step=calibration_step, device=device)
    checkpoint = checkpoint or out.with_suffix(".ckpt")
    with progress_bar("loading") as bar:
        task = bar.add_task("images", total=None, info="")
        data = load_training_set(config.images, size, max_per_folder,
                                 on_image=lambda done, total: bar.update(task, completed=done, total=total))
    with progress_bar("training") as bar:
        task = bar.add_task("steps", total=None, info="")

        def on_step(epoch: int, step: int, steps: int, metrics: dict) -> None:
            bar.update(task, total=steps * epochs, completed=epoch * steps + step,
                       info=f"epoch {epoch + 1}/{epochs} loss {metrics['loss']:.1f}")

        report = train(config, out, checkpoint, data, on_step=on_step, resume=resume)
    console().print(f"{report['images']} images, {report['epochs_done']} epochs, t_nn {report['t_nn']} -> {out}")


@train_app.command("netvlad")
def train_netvlad(
    images: List[Path] = typer.Option(..., "--images", help="a folder of training images; repeat for more"),
    out: Path = typer.Option(..., "--out", "-o", help="centres/PCA file to write (.npz); a .json recipe goes beside it"),
    clusters: int = typer.Option(64, min=2, help="NetVLAD clusters K"),
    pca_dim: int = typer.Option(4096, min=1, help="PCA-whitened length (capped by the data's rank)"),
    max_per_folder: int = typer.Option(0, min=0, help="use an even subsample of at most this many images per folder"),
    features_per_image: int = typer.Option(50, min=1, help="local features per image fed to k-means"),
    seed: int = typer.Option(0, help="seed of the feature subsample, k-means and the PCA"),
    calibration_step: int = typer.Option(1, min=1, help="default t_nn: the median distance between images this "
                                         "many apart in each folder (after --max-per-folder); 10: 1 s at 10 Hz"),
    device: Optional[str] = typer.Option(None, help="torch device [default: cuda when present, else cpu]"),
) -> None:
    """Fit NetVLAD centres and PCA-whitening.

    k-means cluster centres, PCA-whitening and the default thresholds, on EfficientNet-Lite0 features.
    """
    from loopclosure.cli import check_images, console, progress_bar
    from loopclosure_plugins.descriptors.learned.netvlad_fit import FitConfig, fit

    check_images(*images)
    config = FitConfig(images=[str(p) for p in images], clusters=clusters, pca_dim=pca_dim,
                       max_images_per_folder=max_per_folder, features_per_image=features_per_image, seed=seed,
                       calibration_step=calibration_step, device=device)
    with progress_bar("fitting") as bar:
        task = bar.add_task("netvlad", total=None, info="")

        def on_progress(stage: str, done: int, total: int) -> None:
            bar.update(task, completed=done, total=total, info=stage)

        report = fit(config, out, on_progress=on_progress)
    console().print(f"{report['images']} images, VLAD {report['vlad_dim']} -> PCA {report['pca_dim']}, "
                    f"t_nn {report['t_nn']} -> {out}")
