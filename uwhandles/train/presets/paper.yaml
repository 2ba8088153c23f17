# paper: SilhoNet-Fisheye (Sec. III-C) and SilhoNet wherever they say something; see docs/training.md
# (the table "setting | paper/SilhoNet | paper preset | improved preset | why"). Give ImageNet VGG16
# weights with --init vgg16.pth (torchvision's file) as SilhoNet starts from them.
iterations: 400000        # the paper: 400,000 (perspective_direct 356,000 for lack of time; here all 400,000)
downsample: null          # the paper: 3 for baseline/projective, 2 for perspective
batch_size: null          # (image, ROI) pairs; the paper: 2 (baseline/projective), 3 (perspective)
lr: 1.0e-4                # not stated by the paper
lr_decay_every: 0         # the paper halves nothing
grad_clip: 0.0            # the paper clips nothing
roi_box: bbox_amodal      # VisPose's fisheye boxes: all projected mesh vertices
min_visib_fract: 0.0      # SilhoNet filters by area and fill instead (its args_*_train.json):
min_roi_area: 10.0        #   roi_area_thresh 10 (px^2)
min_roi_fill: 0.01        #   roi_fill_thresh 0.01
best_metric: adds_auc     # best.pt by validation ADD-S AUC
model:
  norm: none              # VGG16 as ImageNet-trained: no normalisation layers
  head_norm: instance     # SilhoNet: InstanceNorm on every other convolution ("norm": "IN")
  width: 64               # VGG16
  fusion: silhonet        # SilhoNet's im_vgg16: conv4_3 + conv5_3, 1x1 to 64, upsampled to the input resolution
  fuse_channels: 64
  feature_dropout: 0.5    # SilhoNet: keep_prob 0.5 on the fused features
  roi_size: 128           # SilhoNet's decoder outputs at its ROI grid: the paper's 128x128 silhouettes need a 128 grid
  silhouette_size: 128    # the paper: 128x128
  decoder: silhonet       # SilhoNet's seg_stack (1024-512-256-256, 2 x head_channels)
  decoder_dropout: 0.5    # SilhoNet: keep_prob 0.5 in the decoder
  head_channels: 128
  dropout: 0.5            # the translation / direct branches' FC (SilhoNet's stage-1 keep_prob 0.5)
  roi_geometry: false     # the paper's network has no ROI size/position input
  stage2_width: 64        # ResNet-18's width
references:
  views: 12               # SilhoNet: 12 rendered viewpoints (mdl_im_batch 12)
  size: 224               # SilhoNet: 224x224 (mdl_im_h, mdl_im_w)
  color: true             # SilhoNet's rendered model images are in colour
  encoder: shared         # SilhoNet: through the shared VGG backbone
  resize: silhonet        # SilhoNet's mdl_resize_net: max-pool, two 5x5 transposed convolutions, per view
  channels: 32            # per view (SilhoNet: 32)
stage2:
  arch: resnet18          # SilhoNet's second stage (quat_res)
  norm: instance          # SilhoNet: InstanceNorm in quat_res too
  global_pool: false      # SilhoNet: the last residual block flattened into fc1
  fc_width: 512           # SilhoNet: fc1 512, then fc2 4 x classes
  dropout: 0.2            # SilhoNet's pose training: keep_prob 0.8
  schedule: separate      # SilhoNet trains stage 2 on its own
  batch_size: 16          # SilhoNet's pose training: batch 16
  threshold: 0.3          # SilhoNet thresholds the predicted silhouette at 0.3
silhouettes:
  random: 0               # ground-truth silhouettes of the training objects only
augment:                  # SilhoNet: HSV scaled by U(1/1.5, 1.5)
  hue: 1.5
  saturation: 1.5
  value: 1.5
