# The zstl pipeline. Every path is named here, once, and passed to `zstl <stage>`.
stages:
  generate:
    cmd: zstl generate --params params.yaml --out data/generated --metrics logs/generate.json --timings logs/timings/generate.json
    deps:
      - src/zstl/sim
      - src/zstl/generation.py
      - src/zstl/data.py
      - src/zstl/inputs.py
      - src/zstl/atomic.py
      - src/zstl/keys.py
      - src/zstl/kinematics.py
    params:
      - seed
      - data
      - lidar.num_rays
      - lidar.max_range
    outs:
      - data/generated
      - logs/generate.json:
          cache: false

  split:
    cmd: zstl split --params params.yaml --data data/generated/main --out data/split --metrics logs/split.json
    deps:
      - data/generated/main
      - src/zstl/stages/split.py
      - src/zstl/data.py
      - src/zstl/inputs.py
      - src/zstl/atomic.py
    params:
      - seed
      - split
      - data.shard_size
    outs:
      - data/split
      - logs/split.json:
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
      - src/zstl/batches.py
      - src/zstl/checkpoint.py
      - src/zstl/atomic.py
      - src/zstl/distributed.py
      - src/zstl/modalities.py
      - src/zstl/kinematics.py
      - src/zstl/execution.py
      - src/zstl/data.py
      - src/zstl/inputs.py
      - src/zstl/sim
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
      - logs/train_embedding.csv:
          cache: false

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
      - src/zstl/batches.py
      - src/zstl/checkpoint.py
      - src/zstl/atomic.py
      - src/zstl/distributed.py
      - src/zstl/modalities.py
      - src/zstl/kinematics.py
      - src/zstl/execution.py
      - src/zstl/data.py
      - src/zstl/inputs.py
      - src/zstl/sim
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
      - w_pose
      - w_stop
      - tau
      - data.robot_radius
      - data.dt
      - data.v_max
      - data.w_max
      - embedding.action_hidden
    outs:
      - models/trajectory
      - logs/train_trajectory.csv:
          cache: false

  evaluate:
    cmd: >-
      zstl evaluate --params params.yaml --splits data/split --generated data/generated
      --trajectory models/trajectory --embedding models/embedding --metrics-dir metrics --out eval
      --timings logs/timings/evaluate.json
    deps:
      - data/split/val
      - data/split/test
      - data/split/train
      - data/generated/zs_instructions
      - data/generated/zs_layouts
      - models/trajectory
      - models/embedding
      - src/zstl/metrics.py
      - src/zstl/evaluation
      - src/zstl/policy.py
      - src/zstl/predict.py
      - src/zstl/serving.py
      - src/zstl/model_card.py
      - src/zstl/safety.py
      - src/zstl/modalities.py
      - src/zstl/names.py
      - src/zstl/stages/evaluate.py
      - src/zstl/checkpoint.py
      - src/zstl/models
      - src/zstl/losses.py
      - src/zstl/kinematics.py
      - src/zstl/execution.py
      - src/zstl/sim
      - src/zstl/data.py
      - src/zstl/inputs.py
      - src/zstl/atomic.py
    params:
      - seed
      - evaluate
      - data.dt
      - data.v_max
      - data.w_max
      - data.robot_radius
      - data.arena_size
      - data.collision_substeps
      - data.camera
      - data.held_out_phrasings
      - lidar.num_rays
      - lidar.max_range
      - safety
    outs:
      - eval
    metrics:
      # The headline only, so that `dvc exp show` fits it; every table is eval/tables.json,
      # every metric eval/summary.json. Timings are in MLflow and logs/timings/ (outside DVC:
      # the same params, data and code give the same bytes in every output).
      - metrics/trajectory.json:
          cache: false
      - metrics/safety.json:
          cache: false
      - metrics/reference.json:
          cache: false
      - metrics/embedding.json:
          cache: false

  plot:
    cmd: zstl plot --params params.yaml --eval eval --logs logs --out plots
    deps:
      - eval
      - logs/split.json
      - logs/generate.json
      - logs/train_trajectory.csv
      - logs/train_embedding.csv
      - src/zstl/plots.py
      - src/zstl/report.py
      - src/zstl/names.py
      - src/zstl/render.py
      - src/zstl/sim/scene_json.py
      - src/zstl/stages/plot.py
      - src/zstl/serving.py
      - src/zstl/vega_offline.py
    params:
      - plot
    outs:
      - plots/report.md
      - plots/per_category.csv
      - plots/dvc_plots_template.html
    plots:
      - plots/figures

# The planner in DVC's model registry convention (`dvc artifacts get . zstl-planner`, DVC Studio):
# the same checkpoint that evaluate registers in MLflow as zstl-planner (`@candidate` for the
# workspace), whose version carries the DVC hash of models/trajectory.
artifacts:
  zstl-planner:
    path: models/trajectory
    type: model
    desc: Instruction-following trajectory planner (depth, LiDAR and text to a 50-step plan that says when it stops)
    labels:
      - trajectory-planner
      - pytorch

# `dvc plots show` / `dvc plots diff`: the training curves and the per-category bars, drawn
# from the outputs above; .dvc/config points the page at plot's offline template.
plots:
  - trajectory_total_loss:
      title: Trajectory model, total loss per epoch
      x: epoch
      y:
        logs/train_trajectory.csv: [train_total, val_total]
      y_label: total loss
  - trajectory_nll:
      title: Trajectory model, Gaussian NLL per epoch
      x: epoch
      y:
        logs/train_trajectory.csv: [train_nll, val_nll]
      y_label: NLL
  - trajectory_collision_loss:
      title: Trajectory model, collision loss per epoch
      x: epoch
      y:
        logs/train_trajectory.csv: [train_collision, val_collision]
      y_label: collision loss
  - embedding_total_loss:
      title: Embedding model, total loss per epoch
      x: epoch
      y:
        logs/train_embedding.csv: [train_total, val_total]
      y_label: total loss
  - per_category_pose_success:
      title: Test pose success per category, model against the blind baseline (%)
      template: grouped_bar_horizontal
      x: pose_success_pct
      y:
        plots/per_category.csv: category
      x_label: pose success (%)
