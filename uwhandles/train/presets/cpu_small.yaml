# cpu_small: small throughout, stage 2 included, for trying things on a CPU; stack it on a preset
# (--config paper --config cpu_small). docs/training.md gives its steps/s.
downsample: 8.0               # 2448x2048 -> 306x256
iterations: 2000
num_workers: 0
cache_images: true
log_every: 50
val_every: 500
checkpoint_every: 500
max_val_samples: 200
model:
  width: 8
  fuse_channels: 32
  roi_size: 16
  silhouette_size: 32
  decoder: upsample       # 16 -> 32 by transposed convolutions on either preset (paper's decoder outputs at the grid)
  head_channels: 32
  fc_width: 256
  stage2_width: 8
perspective:
  size: 96
  focal: 84.0
references:
  views: 12
  size: 32
  channels: 8
stage2:
  arch: small
  batch_size: 16
