# The zstl pipeline. Every path is named here, once, and passed to `zstl <stage>`.
stages:
  generate:
    cmd: zstl generate --params params.yaml --out data/generated --metrics metrics/generate.json
    deps:
      - src/zstl/sim
      - src/zstl/generation.py
      - src/zstl/data.py
      - src/zstl/keys.py
      - src/zstl/kinematics.py
    params:
      - seed
      - data
      - lidar.num_rays
      - lidar.max_range
    outs:
      - data/generated
    metrics:
      - metrics/generate.json:
          cache: false

  split:
    cmd: zstl split --params params.yaml --data data/generated/main --out data/split --metrics metrics/split.json
    deps:
      - data/generated/main
      - src/zstl/stages/split.py
      - src/zstl/data.py
    params:
      - seed
      - split
      - data.shard_size
    outs:
      - data/split
    metrics:
      - metrics/split.json:
          cache: false

  train-embedding:
    cmd: >-
      zstl train-embedding --params params.yaml --train data/split/train --val data/split/val
      --out models/embedding --log-csv logs/train_embedding.csv
    deps:
      - data/split/train
      - data/split/val
      - src/zstl/models
      - src/zstl/losses.py
      - src/zstl/train.py
      - src/zstl/stages/train_embedding.py
    params:
      - seed
      - text
      - vision
      - lidar
      - embedding
      - tau
    outs:
      - models/embedding
    plots:
      - logs/train_embedding.csv:
          cache: false
          x: epoch

  train-trajectory:
    cmd: >-
      zstl train-trajectory --params params.yaml --train data/split/train --val data/split/val
      --embedding models/embedding --out models/trajectory --log-csv logs/train_trajectory.csv
    deps:
      - data/split/train
      - data/split/val
      - models/embedding
      - src/zstl/models
      - src/zstl/losses.py
      - src/zstl/train.py
      - src/zstl/stages/train_trajectory.py
    params:
      - seed
      - text
      - vision
      - lidar
      - trajectory
      - w_t
      - w_coll
      - w_c
      - tau
    outs:
      - models/trajectory
    plots:
      - logs/train_trajectory.csv:
          cache: false
          x: epoch
