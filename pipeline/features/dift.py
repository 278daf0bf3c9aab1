"""DIFT (Tang et al., NeurIPS 2023) diffusion features via diffusers, from a local Stable Diffusion 2.1 directory.

The directory has the hub layout of ``stabilityai/stable-diffusion-2-1``: ``unet/``, ``vae/``,
``text_encoder/``, ``tokenizer/``, ``scheduler/``. One feature map per image, with DIFT's settings for
semantic correspondence (the ones Robo-ABC uses):

1. resize (not pad) the image to ``img_size`` × ``img_size`` (768), pixels to [−1, 1];
2. repeat it ``ensemble_size`` (8) times, VAE-encode, ``latent_dist.sample() · scaling_factor`` (a
   different latent sample per copy);
3. add noise at timestep ``t`` (261) with the DDIM scheduler's ``add_noise`` (a different noise per copy);
4. one UNet pass conditioned on the prompt "a photo of a {category}" (empty prompt when the category is
   unknown; no classifier-free guidance);
5. keep the output of up-block ``up_ft_index`` (1: 1/16 resolution, 1280 channels for SD 2.1), stop the
   UNet there, and average over the ensemble.

The map covers the resized square, hence the original image uniformly (:class:`DenseFeatures`' mapping).
Noise is drawn from a generator seeded per call, so the same image gives the same features.
"""

from __future__ import annotations

import contextlib

import numpy as np

from pipeline.features._torch import load_error, load_pretrained, read_json, resize_to, resolve_device
from pipeline.features.base import DenseFeatures, ImageView, check_weights_dir

MODEL_ID = "stabilityai/stable-diffusion-2-1"
REQUIRED = (
    "unet/config.json",
    "vae/config.json",
    "text_encoder/config.json",
    "tokenizer",
    "scheduler/scheduler_config.json",
)


class _Stop(Exception):
    """Raised by the up-block hook: the rest of the UNet is not needed."""


class DiftBackend:
    """DIFT dense matcher (no global embedding)."""

    name = "dift"

    def __init__(
        self,
        weights: str | None,
        device: str = "cpu",
        t: int = 261,
        up_ft_index: int = 1,
        ensemble_size: int = 8,
        img_size: int = 768,
        prompt_template: str = "a photo of a {}",
        seed: int = 0,
    ):
        root = check_weights_dir(weights, self.name, MODEL_ID, REQUIRED)
        # Check the settings against the configs before loading gigabytes of weights.
        n_up = len(read_json(root / "unet" / "config.json").get("up_block_types", ()))
        if not 0 <= up_ft_index < n_up:
            raise ValueError(f"up_ft_index must be in [0, {n_up - 1}] for this UNet, got {up_ft_index}")
        n_t = read_json(root / "scheduler" / "scheduler_config.json").get("num_train_timesteps", 1000)
        if not 0 <= t < n_t:
            raise ValueError(f"timestep t={t} outside the scheduler's {n_t} training timesteps")
        import torch
        from diffusers import AutoencoderKL, DDIMScheduler, UNet2DConditionModel
        from transformers import CLIPTextModel, CLIPTokenizer

        self.device = resolve_device(device)
        self.unet = load_pretrained(UNet2DConditionModel, root, "unet").to(self.device).eval()
        self.vae = load_pretrained(AutoencoderKL, root, "vae").to(self.device).eval()
        self.text_encoder = load_pretrained(CLIPTextModel, root, "text_encoder").to(self.device).eval()
        try:
            self.tokenizer = CLIPTokenizer.from_pretrained(root, subfolder="tokenizer")
            self.scheduler = DDIMScheduler.from_pretrained(root, subfolder="scheduler")
        except (OSError, ValueError) as exc:
            raise load_error(root, exc) from exc
        self.t, self.up_ft_index, self.ensemble_size, self.img_size = t, up_ft_index, ensemble_size, img_size
        self.prompt_template, self.seed = prompt_template, seed
        self._prompts: dict[str, object] = {}
        self.dtype = torch.float32

    def _prompt_embeds(self, category: str | None):
        import torch

        prompt = self.prompt_template.format(category) if category else ""
        if prompt not in self._prompts:
            max_len = min(self.tokenizer.model_max_length, self.text_encoder.config.max_position_embeddings)
            ids = self.tokenizer(
                prompt, padding="max_length", max_length=max_len, truncation=True, return_tensors="pt"
            ).input_ids.to(self.device)
            with torch.inference_mode():
                self._prompts[prompt] = self.text_encoder(ids)[0]
        return self._prompts[prompt]

    def dense(self, view: ImageView) -> DenseFeatures:
        """``(C, h, w)`` DIFT features of one image (h = w = img_size / 16 at up_ft_index 1 for SD 2.1)."""
        import torch

        img = resize_to(view.image, (self.img_size, self.img_size)).astype(np.float32) / 127.5 - 1.0
        x = torch.from_numpy(img).permute(2, 0, 1)[None].to(self.device, self.dtype)
        gen = torch.Generator(device=self.device).manual_seed(self.seed)
        captured = {}

        def hook(_module, _inputs, output):
            captured["ft"] = output
            raise _Stop

        handle = self.unet.up_blocks[self.up_ft_index].register_forward_hook(hook)
        try:
            with torch.inference_mode():
                # As DIFT: the image repeated before encoding, so each copy draws its own latent sample too.
                x = x.repeat(self.ensemble_size, 1, 1, 1)
                latents = self.vae.encode(x).latent_dist.sample(generator=gen) * self.vae.config.scaling_factor
                noise = torch.randn(latents.shape, generator=gen, device=self.device, dtype=self.dtype)
                t = torch.tensor(self.t, dtype=torch.long, device=self.device)
                noisy = self.scheduler.add_noise(latents, noise, t)
                text = self._prompt_embeds(view.category).repeat(self.ensemble_size, 1, 1)
                with contextlib.suppress(_Stop):
                    self.unet(noisy, t, encoder_hidden_states=text)
        finally:
            handle.remove()
        ft = captured["ft"].float().mean(0).cpu().numpy()
        return DenseFeatures(ft, view.size)

    def dense_pair(self, source: ImageView, target: ImageView) -> tuple[DenseFeatures, DenseFeatures]:
        return self.dense(source), self.dense(target)
