# cpu_study: the settings of the first reduced study (improved only, 8,000 steps per variant on
# tiny synthetic data, test frames from the training scenes; docs/training.md). It changes more
# than sizes (norm, dropout, lr), so bench/cpu_study.py now stacks cpu_small on each preset
# instead. Stack it on a preset: --config improved --config cpu_study.
downsample: 4.0
batch_size: 4
iterations: 8000
lr: 1.0e-3
lr_decay_every: 0
grad_clip: 10.0
num_workers: 0
cache_images: true
log_every: 100
val_every: 2000
checkpoint_every: 1000
max_val_samples: 0
best_metric: adds_auc
model:
  norm: group
  width: 4
  fuse_channels: 16
  roi_size: 8
  silhouette_size: 32
  head_channels: 16
  fc_width: 64
  dropout: 0.0
  stage2_width: 8
perspective:
  size: 48
  focal: 60.0            # +-22 deg (the paper's 400 px at f 350: +-30): at 48 px a handle needs the pixels (40: orientation 0.82 -> 0.52 of the constant's)
references:
  views: 4
  size: 16
  channels: 4
  encoder: small
stage2:
  arch: small
  batch_size: 16
  lr: 1.0e-3
  threshold: 0.3
silhouettes:
  random: 500             # uniform on SO(3): stage 2 must answer for viewpoints the training frames never show
