openapi: 3.0.3
info:
  title: voxeld
  version: 0.2.0
  description: >
    LiDAR 3D object detection (VoxelNet) over HTTP. Boxes are [x, y, z, dx, dy, dz, heading] in the LiDAR frame
    (x forward, y left, z up, metres; heading about +z). Every failure is a JSON Error with the status below.
    Routes that change state (model load, jobs) need 'Authorization: Bearer KEY' when the server has a key; with
    --auth-all every route but /health and /ready does.
servers:
  - url: http://127.0.0.1:8080
tags:
  - {name: service, description: "Liveness, readiness, metrics and this contract"}
  - {name: models, description: "The served model and the checkpoints it can swap to"}
  - {name: detection, description: "3D boxes for one point cloud"}
  - {name: jobs, description: "Training and evaluation jobs run in child processes"}
  - {name: tracking, description: "Streams of scans: each detection with the id and velocity of its track"}
  - {name: viewer, description: "The web viewer and what it reads: frames under a data root, their ground truth, points"}
components:
  securitySchemes:
    bearer:
      type: http
      scheme: bearer
  schemas:
    Error:
      type: object
      required: [error]
      properties:
        error:
          type: object
          required: [code, type, message]
          properties:
            code: {type: integer, example: 422}
            type:
              type: string
              enum: [invalid_request, authentication, forbidden, not_found, conflict, payload_too_large,
                     uri_too_long, headers_too_large, unsupported_media_type, unprocessable, too_many_requests, unavailable,
                     insufficient_storage, internal]
            message: {type: string}
    Box:
      type: array
      description: "[x, y, z, dx, dy, dz, heading], LiDAR frame"
      items: {type: number}
      minItems: 7
      maxItems: 7
    Detection:
      type: object
      required: [label, score, box]
      properties:
        label: {type: string, example: Car}
        score: {type: number, minimum: 0, maximum: 1}
        box: {$ref: '#/components/schemas/Box'}
        camera_box:
          type: array
          description: "KITTI camera label [h, w, l, x, y, z, ry] (with a calibration)"
          items: {type: number}
          minItems: 7
          maxItems: 7
        bbox:
          description: "2D box [x1, y1, x2, y2] in the left image (with a calibration), null outside it"
          nullable: true
          type: array
          items: {type: number}
        alpha: {type: number}
        in_camera_view:
          type: boolean
          description: >
            fov=full with a calibration: whether the box lies in the camera's view (in front of the camera and
            projecting into the image); only such boxes carry camera_box, bbox and alpha
    Timings:
      type: object
      required: [voxelize, vfe, backbone_3d, backbone_2d, dense_head, roi_head, postprocess, total]
      properties:
        voxelize: {type: number}
        vfe: {type: number}
        backbone_3d: {type: number}
        backbone_2d: {type: number}
        dense_head: {type: number}
        roi_head: {type: number, description: "the second stage (RoI pooling and refinement); 0 for one stage"}
        postprocess: {type: number}
        total: {type: number}
    DetectResponse:
      type: object
      required: [detections, fov, num_points, timings_ms, model, model_name]
      properties:
        detections:
          type: array
          items: {$ref: '#/components/schemas/Detection'}
        fov:
          type: string
          enum: [front, full]
          description: "front: the model's range ahead (the camera's view with a calibration); full: all around"
        camera_view_note:
          type: string
          description: "fov=full with a calibration: says which boxes carry camera fields and how many are in view"
        num_points: {type: integer}
        timings_ms: {$ref: '#/components/schemas/Timings'}
        model: {type: string, description: "checksum of the checkpoint that answered"}
        model_name: {type: string, description: "the name of the served model that answered"}
    TrackedDetection:
      allOf:
        - {$ref: '#/components/schemas/Detection'}
        - type: object
          required: [track_id]
          properties:
            track_id:
              type: integer
              nullable: true
              description: "its track's id in the stream; null where it scored below min_score, or below birth_score unmatched"
            velocity:
              type: array
              description: "m/s [vx, vy, vz] in this scan's LiDAR frame: over the ground with poses (or ego_motion=icp), else relative to the sensor"
              items: {type: number}
              minItems: 3
              maxItems: 3
            age: {type: integer, description: "scans since the track was born (1: this one)"}
            hits: {type: integer, description: "scans the track was matched in"}
            confirmed: {type: boolean, description: "hits >= min_hits"}
    StreamFrameResponse:
      type: object
      required: [detections, fov, num_points, timings_ms, model, model_name, stream]
      properties:
        detections:
          type: array
          items: {$ref: '#/components/schemas/TrackedDetection'}
        fov: {type: string, enum: [front, full]}
        camera_view_note: {type: string}
        num_points: {type: integer}
        timings_ms: {$ref: '#/components/schemas/Timings'}
        model: {type: string}
        model_name: {type: string}
        stream:
          type: object
          required: [name, frame, tracks]
          properties:
            name: {type: string}
            frame: {type: integer, description: "this frame's number in the stream, from 1"}
            tracks: {type: integer, description: "tracks alive after it"}
    TrackerSettings:
      type: object
      required: [association, max_misses, min_hits, birth_score, min_score, max_tracks, ego_motion]
      properties:
        association: {type: string, enum: [mahalanobis, iou, distance, none]}
        max_misses: {type: integer}
        min_hits: {type: integer}
        birth_score: {type: number}
        min_score: {type: number}
        max_tracks: {type: integer}
        ego_motion: {type: string, enum: [none, icp]}
    StreamSummary:
      type: object
      required: [name, frames, tracks, idle_seconds, model, state_bytes, registration_failures, tracker]
      properties:
        name: {type: string}
        frames: {type: integer}
        tracks: {type: integer, description: "tracks alive"}
        idle_seconds: {type: number}
        model: {type: string, description: "the served model of its last frame"}
        state_bytes: {type: integer, description: "what the stream holds: its tracks, and with ego_motion=icp its last scan"}
        registration_failures: {type: integer, description: "scans ICP could not register (the last step was kept)"}
        tracker: {$ref: '#/components/schemas/TrackerSettings'}
    StreamList:
      type: object
      required: [streams, max_streams, idle_seconds]
      properties:
        streams:
          type: array
          items: {$ref: '#/components/schemas/StreamSummary'}
        max_streams: {type: integer}
        idle_seconds: {type: number}
    TrackState:
      type: object
      required: [id, label, box, velocity, age, hits, misses, score, confirmed]
      properties:
        id: {type: integer}
        label: {type: string}
        box: {$ref: '#/components/schemas/Box'}
        velocity:
          type: array
          items: {type: number}
          minItems: 3
          maxItems: 3
        age: {type: integer}
        hits: {type: integer}
        misses: {type: integer, description: "scans since it was last matched (0: matched in the last)"}
        score: {type: number, description: "mean score of the detections matched"}
        confirmed: {type: boolean}
    StreamState:
      type: object
      required: [name, frames, tracks, idle_seconds, model, state_bytes, registration_failures, tracker]
      properties:
        name: {type: string}
        frames: {type: integer}
        idle_seconds: {type: number}
        model: {type: string}
        state_bytes: {type: integer}
        registration_failures: {type: integer}
        tracker: {$ref: '#/components/schemas/TrackerSettings'}
        tracks:
          type: array
          description: "every live track, boxes and velocities in the last scan's LiDAR frame"
          items: {$ref: '#/components/schemas/TrackState'}
    DetectPathRequest:
      type: object
      required: [path]
      properties:
        path: {type: string, description: "a .bin, .pcd or .ply file under one of the server's data roots"}
        calib_path: {type: string, description: "a KITTI calib file under a data root"}
        image_path: {type: string, description: "the frame's camera image under a data root (format png, view camera)"}
        score_threshold: {type: number, minimum: 0, maximum: 1}
        nms_iou: {type: number, minimum: 0, maximum: 1}
        first_stage_only: {type: boolean, description: "a two-stage model answers with its dense head's own boxes"}
        test_time_flip: {type: boolean, description: "see the test_time_flip query parameter"}
        fov: {type: string, enum: [front, full], default: front, description: "see the fov query parameter"}
        classes: {type: array, items: {type: string}}
        model: {type: string, description: "see the model query parameter"}
        format: {type: string, enum: [json, kitti, png]}
        view: {type: string, enum: [bev, camera]}
    FrameFiles:
      type: object
      required: [id, cloud, calib, label, image]
      properties:
        id: {type: string, example: "000008"}
        cloud: {type: string, description: "the point cloud (.bin, .pcd or .ply)"}
        calib: {type: string, nullable: true}
        label: {type: string, nullable: true}
        image: {type: string, nullable: true}
    FrameList:
      type: object
      required: [root, layout, split, set, total, offset, frames]
      properties:
        root: {type: string}
        layout:
          type: string
          enum: [kitti, files]
          description: "kitti: ROOT/{training,testing}/velodyne...; files: a directory of .bin / .pcd / .ply scans"
        split: {type: string, nullable: true, enum: [training, testing, null]}
        set: {type: string, nullable: true, description: "the ImageSets file the frames come from"}
        total: {type: integer, description: "frames in the tree (or set), of which this page lists some"}
        offset: {type: integer}
        frames: {type: array, items: {$ref: '#/components/schemas/FrameFiles'}}
    GroundTruthBox:
      type: object
      required: [label, box, truncated, occluded, difficulty]
      properties:
        label: {type: string}
        box: {$ref: '#/components/schemas/Box'}
        truncated: {type: number}
        occluded: {type: integer}
        difficulty:
          type: string
          nullable: true
          enum: [easy, moderate, hard, null]
          description: "the easiest KITTI difficulty that counts the object; null when even hard ignores it"
    Frame:
      allOf:
        - {$ref: '#/components/schemas/FrameFiles'}
        - type: object
          required: [ground_truth]
          properties:
            ground_truth:
              type: array
              description: "the label's objects as LiDAR-frame boxes (DontCare left out); empty without label or calib"
              items: {$ref: '#/components/schemas/GroundTruthBox'}
    ModelInfo:
      type: object
      required: [name, default, path, checksum, config_name, config, classes, point_range, epochs_trained, notes,
                 metrics, parameters, ensemble_size, weight_bytes, surround_built]
      properties:
        name: {type: string, description: "what detection names it by (POST /v1/detect?model=NAME)"}
        default: {type: boolean, description: "detection without a model name runs on this one"}
        path: {type: string}
        checksum: {type: string}
        config_name: {type: string}
        config: {type: string, description: "the checkpoint's full config (key = value lines)"}
        classes: {type: array, items: {type: string}}
        point_range: {type: array, items: {type: number}, minItems: 6, maxItems: 6}
        surround:
          type: object
          required: [sectors, sector_point_range, margin_m, full_radius_m]
          description: "fov=full: the scan's quarter-turn sectors, each detected on this wider grid"
          properties:
            sectors: {type: integer, example: 4}
            sector_point_range: {type: array, items: {type: number}, minItems: 6, maxItems: 6}
            margin_m: {type: number, description: "points kept beyond each side of a sector's 90-degree wedge"}
            full_radius_m: {type: number, description: "every azimuth is covered out to this range"}
        epochs_trained: {type: integer}
        parameters: {type: integer, description: "of every model the checkpoint holds"}
        ensemble_size:
          type: integer
          minimum: 1
          maximum: 2
          description: >
            1 for one model; 2 for an ensemble checkpoint (voxeld export --model A --model B): both models detect each
            cloud at half the score threshold and their boxes are fused, a box both find keeping the score-weighted
            mean box and the mean score. config_name and config are the first model's.
        weight_bytes: {type: integer, description: "the float32 weights in memory"}
        surround_built:
          type: boolean
          description: "the fov=full sector detector (its own copy of the weights) was built by a first fov=full request"
        notes: {type: string}
        metrics:
          type: object
          additionalProperties: true
          description: >
            What was measured of this checkpoint: the key = value lines of NAME.metrics beside it (the committed model's
            card figures), and "epochs" (a train job's epochs.json) for a job's checkpoint; empty when nothing was
            recorded.
    ModelList:
      type: object
      required: [models, default, available]
      properties:
        models:
          type: array
          description: the served models, by name
          items: {$ref: '#/components/schemas/ModelInfo'}
        default: {type: string, nullable: true, description: "the model a detection naming none runs on"}
        available:
          type: array
          description: the checkpoints of the model directory (--model-dir), loadable by file name
          items:
            type: object
            required: [name, path, bytes]
            properties:
              name: {type: string}
              path: {type: string}
              bytes: {type: integer}
    LoadRequest:
      type: object
      description: exactly one of name, path or job; optionally the name to serve it as
      properties:
        name: {type: string, description: "a checkpoint in the model directory"}
        path: {type: string, description: "a checkpoint under a data root"}
        job: {type: integer, description: "a succeeded train job, whose checkpoint is loaded"}
        model:
          type: string
          pattern: '^[A-Za-z0-9._-]{1,64}$'
          description: "the name to serve it as, replacing the model of that name if there is one; default: the default model's name (a server of one model swaps it)"
        default: {type: boolean, default: false, description: "make it the default model"}
    Dataset:
      type: object
      description: >
        A KITTI tree under a data root ({"root", "split"}) or a SynthKITTI set the job simulates first
        ({"synthkitti": {"frames", "seed"}}). split names an ImageSets file (default train, or val for validation
        and eval); without that file every frame is used.
      properties:
        root: {type: string}
        split: {type: string, pattern: "^[A-Za-z0-9_.-]+$", maxLength: 64, example: train}
        synthkitti:
          type: object
          properties:
            frames: {type: integer, minimum: 2, maximum: 20000}
            seed: {type: integer, minimum: 0}
            val_fraction: {type: number, minimum: 0, maximum: 1, description: "share of frames in ImageSets/val.txt, in (0, 1)"}
    TrainJobRequest:
      type: object
      required: [kind, data]
      properties:
        kind: {type: string, enum: [train]}
        config: {type: string, description: "a built-in config (kitti_voxelnet, kitti_voxelnet_roi, kitti_voxel_rcnn, cpu_default, cpu_default_roi, cpu_real_roi) or a config file under a data root", default: cpu_default_roi}
        set: {type: object, additionalProperties: true, description: "config overrides KEY -> VALUE"}
        data: {type: array, minItems: 1, items: {$ref: '#/components/schemas/Dataset'}}
        val: {type: array, items: {$ref: '#/components/schemas/Dataset'}}
        epochs: {type: integer, minimum: 1}
        batch_size: {type: integer, minimum: 1}
        seed: {type: integer, minimum: 0}
        max_frames: {type: integer, minimum: 0, description: "frames a dataset at most (0 = all)"}
        val_every: {type: integer, minimum: 1}
        early_stop:
          type: object
          additionalProperties: false
          description: >
            stop at the end of an epoch once the validation's Car moderate 3D AP40 has not gained min_delta points
            over the last `patience` validations (voxeld train --early-stop); epochs stays the cap and sets the
            schedule. Needs val (422 otherwise). The train directory's validation.png is the learning curve.
          properties:
            patience: {type: integer, minimum: 1, maximum: 1000, default: 3}
            min_delta: {type: number, minimum: 0, maximum: 100, default: 1}
        workers:
          type: integer
          minimum: 1
          maximum: 16
          default: 1
          description: >
            data-parallel ranks on the server's machine (voxeld train --local-ranks), each a child process of the
            job with the server's --job-threads; each rank trains batch_size frames a step, so the global batch is
            workers x batch_size. Rank 0 writes progress, checkpoints and losses; cancel and resume work as for one.
        checkpoint_minutes: {type: number, description: "checkpoint at least this often (default 2)"}
        resume_from:
          type: object
          required: [job]
          description: continue another train job's run (its checkpoint, losses and epochs are copied first)
          properties:
            job: {type: integer}
        bank:
          type: array
          items: {$ref: '#/components/schemas/Dataset'}
          description: >
            labelled real KITTI trees under a data root ({"root", "split"}) whose objects the config's
            aug_bank_objects pastes into training frames (turned about the sensor, on the ground, merged along the
            rays); required when aug_bank_objects > 0 (422 otherwise)
        negatives:
          type: array
          items: {$ref: '#/components/schemas/Dataset'}
          description: >
            trees of `voxeld mine-negatives` under a data root ({"root", "split"}): a model's confident detections
            far from every label of real frames, which the config's aug_negative_objects pastes into training frames
            as unlabelled background (placed as the bank's objects); required when aug_negative_objects > 0 (422
            otherwise)
        init:
          type: object
          description: "fine-tuning: start from this checkpoint's weights (exactly one of name, path, job); 422 when they do not fit the config"
          properties:
            name: {type: string}
            path: {type: string}
            job: {type: integer}
        teacher:
          type: object
          description: >-
            distillation: a checkpoint (one model or an ensemble; exactly one of name, path, job) whose scores blend
            into the score targets, set.distill_alpha its share; required when distill_alpha > 0 and refused (422)
            without it
          properties:
            name: {type: string}
            path: {type: string}
            job: {type: integer}
    EvalJobRequest:
      type: object
      required: [kind, data]
      properties:
        kind: {type: string, enum: [eval]}
        model:
          type: object
          description: "exactly one of name (model directory), path, job or served (a served model's name); default: the default served model"
          properties:
            name: {type: string}
            path: {type: string}
            job: {type: integer}
            served: {type: string}
        data:
          description: >
            one dataset, or a list of datasets scored as one set (a detection step each into a result directory of
            its own, one evaluation of all their frames: the real frames of several drives, whose frame ids may
            collide); the report's per-frame ids are then "K/ID", K the dataset's 1-based position; the same frame of
            the same tree listed twice is refused (422); at most 16
          oneOf:
            - {$ref: '#/components/schemas/Dataset'}
            - {type: array, minItems: 1, maxItems: 16, items: {$ref: '#/components/schemas/Dataset'}}
        classes: {type: array, items: {type: string}, default: [Car, Pedestrian, Cyclist]}
        first_stage_only:
          type: boolean
          default: false
          description: "a two-stage model is scored on its dense head's (RPN's) own boxes: the second stage's gain"
        test_time_flip:
          type: boolean
          default: false
          description: "each frame detected with its mirror image, the boxes fused (voxeld detect --test-time-flip)"
        bootstrap:
          type: integer
          minimum: 0
          maximum: 10000
          default: 0
          description: >
            resample the frames this many times with replacement (voxeld eval --bootstrap): every AP of the report
            gets its 90% interval (AP40_interval, AP11_interval) and the report a "bootstrap" entry
        detections:
          type: array
          description: >
            KITTI result files made elsewhere, a directory for each dataset of data (in the same order, inside the
            data roots): they are scored as they are and no model runs (model, first_stage_only and test_time_flip
            are then refused); SynthKITTI datasets have none
          items:
            type: object
            required: [root]
            properties:
              root: {type: string}
        plots:
          type: boolean
          default: true
          description: "the precision-recall plots (PNG) among the artifacts; most of a small set's scoring time"
    JobProgress:
      type: object
      description: >
        What the running step reports. train: epoch, epochs, step, steps, loss (total and per component), lr,
        samples_per_second, eta_seconds, epochs_done; detect: frames_done, frames, eta_seconds.
      properties:
        step_name: {type: string, enum: [simulate, train, detect, eval, track, eval-tracking]}
        step_index: {type: integer, description: "which of the job's step_count steps (simulate, train, ...) runs, from 1"}
        step_count: {type: integer}
        steps: {type: integer, description: "train: the run's optimiser steps in all (step counts up to it)"}
        fraction: {type: number, minimum: 0, maximum: 1}
        eta_seconds: {type: number}
        epoch: {type: integer}
        epochs: {type: integer}
        step: {type: integer}
        loss:
          type: object
          properties:
            total: {type: number}
            positive_cls: {type: number}
            negative_cls: {type: number}
            regression: {type: number}
            direction: {type: number}
            roi_confidence: {type: number}
            roi_regression: {type: number}
        frames_done: {type: integer}
        frames: {type: integer}
        epochs_done: {type: array, items: {$ref: '#/components/schemas/EpochRecord'}}
    EpochRecord:
      type: object
      required: [epoch, train_loss, seconds]
      properties:
        epoch: {type: integer}
        train_loss: {type: number}
        seconds: {type: number}
        samples: {type: integer, description: "training samples seen by the end of the epoch (all ranks)"}
        val_loss: {type: number}
        mean_frame_iou: {type: number}
        car_moderate:
          type: object
          properties:
            3d_ap40: {type: number}
            bev_ap40: {type: number}
            3d_ap11: {type: number}
        moderate:
          type: object
          description: "every class the model detects (Car, Pedestrian, Cyclist), moderate difficulty, the official IoU set"
          additionalProperties:
            type: object
            required: [3d_ap40, bev_ap40, 3d_ap11]
            properties:
              3d_ap40: {type: number}
              bev_ap40: {type: number}
              3d_ap11: {type: number}
    LossPoint:
      type: object
      required: [epoch, step, split, total, positive_cls, negative_cls, regression, direction]
      properties:
        epoch: {type: integer}
        step: {type: integer}
        split: {type: string, enum: [train, val]}
        total: {type: number}
        positive_cls: {type: number}
        negative_cls: {type: number}
        regression: {type: number}
        direction: {type: number}
        lr: {type: number}
        roi_confidence: {type: number, description: "two-stage models: the RoI head's confidence BCE"}
        roi_regression: {type: number, description: "two-stage models: the RoI head's residual SmoothL1"}
    ApPair:
      type: object
      required: [AP11, AP40]
      properties:
        AP11: {type: number, description: "11-point interpolated AP in percent"}
        AP40: {type: number, description: "40-point AP in percent (the official metric since 2019)"}
    EvalReport:
      type: object
      description: >
        As `voxeld eval --json`: for the strict (official) and lenient IoU sets, each class's IoU thresholds,
        ground-truth counts and, per metric (bbox, bev, 3d, aos) and difficulty (easy, moderate, hard), AP11, AP40,
        the 41-point precision curve and (bbox, bev, 3d) recall_at_1_false_a_frame (percent: the highest recall of
        the devkit's sampled thresholds with at most one false positive a scored frame); `ceiling`, per difficulty,
        the AP11 and AP40 a perfect detector scores on
        those counts (the devkit's recall sampling caps AP at (n - 1) / 40 for n <= 40 objects: 30 for 13); plus the
        per-frame IoU of cars. In a Job (eval jobs, GET /v1/jobs/{id}
        only) it is null until the eval step has written it.
      nullable: true
      required: [frames, strict, lenient, per_frame_iou]
      properties:
        frames: {type: integer}
        frames_without_results: {type: array, items: {type: string}}
        recall_points: {type: integer}
        ap_definition: {type: object, additionalProperties: {type: string}, description: what AP11 and AP40 mean}
        strict: {type: object, additionalProperties: true}
        lenient: {type: object, additionalProperties: true}
        per_frame_iou: {type: object, additionalProperties: true}
        bootstrap:
          type: object
          description: "with a bootstrap: how the intervals were drawn"
          properties:
            samples: {type: integer}
            level: {type: number}
            seed: {type: integer}
            method: {type: string}
    TrackingReport:
      type: object
      description: >
        As `voxeld eval-tracking --json`: the sequences, and for each protocol asked for (kitti_devkit, the official
        KITTI tracking devkit's CLEAR MOT, fractions: 1.0 = 100 %; trackeval, TrackEval's HOTA family (the mean over
        alpha 0.05 .. 0.95, per_alpha beside it), CLEAR and Identity) the figures per class and per sequence.
      nullable: true
      required: [sequences]
      properties:
        sequences: {type: array, items: {type: string}}
        kitti_devkit:
          type: object
          required: [classes, per_sequence]
          properties:
            classes: {type: object, additionalProperties: {type: object, additionalProperties: true}}
            per_sequence: {type: object, additionalProperties: true}
        trackeval:
          type: object
          required: [classes, per_sequence]
          properties:
            classes: {type: object, additionalProperties: {type: object, additionalProperties: true}}
            per_sequence: {type: object, additionalProperties: true}
    TrackingJobRequest:
      type: object
      required: [kind, data]
      properties:
        kind: {type: string, enum: [eval-tracking]}
        model:
          type: object
          description: "as an eval job's; default: the default served model"
          properties:
            name: {type: string}
            path: {type: string}
            job: {type: integer}
            served: {type: string}
        data:
          type: object
          required: [root]
          properties:
            root: {type: string, description: "a KITTI tracking tree under a data root: SPLIT/velodyne/SSSS/NNNNNN.bin, SPLIT/calib/SSSS.txt"}
            split: {type: string, default: training}
            sequences: {type: array, items: {type: string, pattern: '^[0-9]{4}$'}, maxItems: 64, description: "default: every sequence"}
            labels: {type: string, description: "the label_02 directory (SSSS.txt track labels); default ROOT/SPLIT/label_02"}
        classes: {type: array, items: {type: string, enum: [Car, Pedestrian]}, default: [Car, Pedestrian]}
        protocol: {type: string, enum: [devkit, trackeval, both], default: both}
        ego_motion: {type: string, enum: [none, icp], default: none}
        tracker:
          type: object
          properties:
            association: {type: string, enum: [mahalanobis, iou, distance, none]}
            max_misses: {type: integer}
            min_hits: {type: integer}
            birth_score: {type: number}
            min_score: {type: number}
    Job:
      type: object
      required: [id, kind, state, created_at, started_at, finished_at, error, runs, request, progress, steps]
      properties:
        id: {type: integer}
        kind: {type: string, enum: [train, eval, eval-tracking]}
        state: {type: string, enum: [queued, running, succeeded, failed, cancelled, interrupted]}
        created_at: {type: number, description: "Unix seconds"}
        started_at: {type: number, nullable: true}
        finished_at: {type: number, nullable: true}
        error: {type: string, nullable: true, description: "why it failed, was cancelled or was interrupted"}
        runs: {type: integer, description: "times started (a resume adds one)"}
        replica:
          type: string
          nullable: true
          description: >
            the server (--replica-id) running the job, or that ran it last; null before it first starts and while it
            waits queued again
        request: {type: object, additionalProperties: true, description: "the request as the server normalised it"}
        progress: {$ref: '#/components/schemas/JobProgress'}
        steps:
          type: array
          description: >
            every step each run of the job started (a resume adds its own), with the command it ran in the job's
            directory, its start and end (Unix seconds) and its outcome; finished_at, seconds and outcome are null
            while it runs (or when the server stopped during it)
          items:
            type: object
            required: [run, index, count, name, command, started_at, finished_at, seconds, outcome]
            properties:
              run: {type: integer}
              index: {type: integer, description: "which of the run's count steps, from 1"}
              count: {type: integer}
              name: {type: string, enum: [simulate, train, detect, eval, track, eval-tracking]}
              command: {type: string, example: "voxeld train --config cpu_default_roi --data ..."}
              started_at: {type: number}
              finished_at: {type: number, nullable: true}
              seconds: {type: number, nullable: true}
              outcome: {type: string, nullable: true, description: "succeeded, or how it ended (exited with code 1, was killed by signal 9, ...)"}
        checkpoint: {type: string, nullable: true, description: "train jobs - the latest checkpoint"}
        summary:
          type: object
          description: eval jobs - moderate-difficulty AP11 and AP40 per class and metric (strict IoU set)
          properties:
            difficulty: {type: string}
            iou_set: {type: string}
            mean_frame_iou: {type: number}
            classes:
              type: object
              additionalProperties:
                type: object
                additionalProperties: {$ref: '#/components/schemas/ApPair'}
        loss_history: {type: array, items: {$ref: '#/components/schemas/LossPoint'}, description: "GET /v1/jobs/{id} only"}
        epochs: {type: array, items: {$ref: '#/components/schemas/EpochRecord'}, description: "GET /v1/jobs/{id} only"}
        tracking_summary:
          type: object
          description: "eval-tracking jobs - per class, the devkit's MOTA, MOTP, IDS and FRAG (kitti_devkit.*) and TrackEval's HOTA, DetA, AssA, IDF1 and IDSW (trackeval.*)"
          additionalProperties:
            type: object
            additionalProperties: {type: number}
        report:
          description: "GET /v1/jobs/{id} only; null until the job's last step has written it"
          anyOf:
            - {$ref: '#/components/schemas/EvalReport'}
            - {$ref: '#/components/schemas/TrackingReport'}
    Cluster:
      type: object
      required: [store, shared, replica, lease_seconds, queued, replicas, leases]
      properties:
        store: {type: string, description: "sqlite:PATH or postgresql://USER@HOST:PORT/DB (no password)", example: "postgresql://voxeld@db:5432/voxeld"}
        shared: {type: boolean, description: "true on PostgreSQL: replicas share the store and take each other's jobs"}
        replica: {type: string, description: "the replica that answered"}
        lease_seconds: {type: number}
        queued: {type: integer, description: "jobs waiting, of the whole cluster"}
        replicas:
          type: array
          description: replicas that renewed their leases in the last three lease periods
          items:
            type: object
            required: [id, address, started_at, heartbeat_at, alive, max_running, running]
            properties:
              id: {type: string}
              address: {type: string, description: "where it listens (--host:--port)"}
              started_at: {type: number}
              heartbeat_at: {type: number}
              alive: {type: boolean, description: "renewed within the last lease period"}
              max_running: {type: integer, description: "its --max-jobs"}
              running: {type: array, items: {type: integer}, description: "ids of the jobs it runs"}
        leases:
          type: array
          items:
            type: object
            required: [job, kind, replica, lease_until, step_name]
            properties:
              job: {type: integer}
              kind: {type: string}
              replica: {type: string}
              lease_until: {type: number, description: "Unix seconds; past it, another replica takes the job"}
              step_name: {type: string, nullable: true}
    JobList:
      type: object
      required: [jobs]
      properties:
        jobs: {type: array, items: {$ref: '#/components/schemas/Job'}}
    ArtifactList:
      type: object
      required: [job, artifacts]
      properties:
        job: {type: integer}
        artifacts:
          type: array
          items:
            type: object
            required: [name, bytes, url]
            properties:
              name: {type: string, example: train/latest.ckpt}
              bytes: {type: integer}
              url: {type: string}
  parameters:
    JobId:
      name: id
      in: path
      required: true
      schema: {type: integer}
  responses:
    Error:
      description: An error
      content:
        application/json:
          schema: {$ref: '#/components/schemas/Error'}
    UriTooLong:
      description: The request line is over the HTTP library's 8 KiB (type uri_too_long); send long values in a body
      content:
        application/json:
          schema: {$ref: '#/components/schemas/Error'}
    QueueFull:
      description: >
        --max-queued-jobs jobs already wait (type too_many_requests); Retry-After says when to try again
      headers:
        Retry-After: {schema: {type: integer}, description: seconds}
      content:
        application/json:
          schema: {$ref: '#/components/schemas/Error'}
    StorageFull:
      description: >
        The disk, a quota or a file-size limit refused a write the request needed (type insufficient_storage):
        nothing of the request was stored, what was stored before stays, and the server goes on serving
      content:
        application/json:
          schema: {$ref: '#/components/schemas/Error'}
paths:
  /health:
    get:
      tags: [service]
      summary: Liveness
      responses:
        '200':
          description: The process is up
          content:
            application/json:
              schema:
                type: object
                required: [status]
                properties:
                  status: {type: string, enum: [ok]}
  /ready:
    get:
      tags: [service]
      summary: Readiness (503 until a model is loaded and warmed up)
      responses:
        '200':
          description: Ready
          content:
            application/json:
              schema:
                type: object
                required: [status, model, models]
                properties:
                  status: {type: string, enum: [ready]}
                  model: {type: string, description: "the default model's checksum"}
                  models: {type: array, items: {type: string}, description: "the served models' names"}
                  jobs:
                    type: string
                    description: >-
                      "available", or "unavailable: WHY" where the state directory could not be opened (a full
                      disk): detections are served, job routes answer 503
        '503': {$ref: '#/components/responses/Error'}
  /metrics:
    get:
      tags: [service]
      summary: Prometheus text metrics
      responses:
        '200':
          description: Metrics in the Prometheus text format
          content:
            text/plain:
              schema: {type: string}
        '401': {$ref: '#/components/responses/Error'}
  /openapi.yaml:
    get:
      tags: [service]
      summary: This document
      responses:
        '200':
          description: OpenAPI 3
          content:
            application/yaml:
              schema: {type: string}
        '401': {$ref: '#/components/responses/Error'}
  /openapi.json:
    get:
      tags: [service]
      summary: This document as JSON
      responses:
        '200':
          description: OpenAPI 3
          content:
            application/json:
              schema: {type: object}
        '401': {$ref: '#/components/responses/Error'}
  /docs:
    get:
      tags: [service]
      summary: This document as a web page
      responses:
        '200':
          description: HTML
          content:
            text/html:
              schema: {type: string}
        '401': {$ref: '#/components/responses/Error'}
  /:
    get:
      tags: [viewer]
      summary: Leads to the web viewer
      responses:
        '302':
          description: "Location: /viewer"
  /viewer:
    get:
      tags: [viewer]
      summary: The web viewer (detections in 3D, jobs and their curves)
      description: >
        One page served from files embedded at build time (three.js from Debian's libjs-three); it makes no request
        to another origin (Content-Security-Policy default-src 'self'). Public even with --auth-all: the page holds
        no data, and every API call it makes sends the key the user types in (kept in sessionStorage).
      responses:
        '200':
          description: HTML
          content:
            text/html:
              schema: {type: string}
  /viewer/{file}:
    get:
      tags: [viewer]
      summary: The viewer's scripts and style sheet
      parameters:
        - {name: file, in: path, required: true, schema: {type: string, example: viewer.js}}
      responses:
        '200':
          description: The file
          content:
            text/javascript:
              schema: {type: string}
            text/css:
              schema: {type: string}
            text/html:
              schema: {type: string}
        '404': {$ref: '#/components/responses/Error'}
  /v1/frames:
    get:
      tags: [viewer]
      summary: The frames of a KITTI tree (or a directory of scans) under a data root
      parameters:
        - {name: root, in: query, required: true, schema: {type: string}, description: "a directory under a data root"}
        - {name: split, in: query, schema: {type: string, enum: [training, testing], default: training}}
        - {name: set, in: query, schema: {type: string}, description: "an ImageSets file name (val, train, ...)"}
        - {name: offset, in: query, schema: {type: integer, minimum: 0, default: 0}}
        - {name: limit, in: query, schema: {type: integer, minimum: 1, maximum: 1000, default: 200}}
      responses:
        '200':
          description: A page of the frames, in id order
          content:
            application/json:
              schema: {$ref: '#/components/schemas/FrameList'}
        '400': {$ref: '#/components/responses/Error'}
        '401': {$ref: '#/components/responses/Error'}
        '403': {$ref: '#/components/responses/Error'}
        '404': {$ref: '#/components/responses/Error'}
        '414': {$ref: '#/components/responses/UriTooLong'}
        '422': {$ref: '#/components/responses/Error'}
  /v1/frames/{id}:
    get:
      tags: [viewer]
      summary: One frame's files and its ground truth as LiDAR-frame boxes
      parameters:
        - {name: id, in: path, required: true, schema: {type: string, example: "000008"}}
        - {name: root, in: query, required: true, schema: {type: string}}
        - {name: split, in: query, schema: {type: string, enum: [training, testing], default: training}}
      responses:
        '200':
          description: The frame
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Frame'}
        '400': {$ref: '#/components/responses/Error'}
        '401': {$ref: '#/components/responses/Error'}
        '403': {$ref: '#/components/responses/Error'}
        '404': {$ref: '#/components/responses/Error'}
  /v1/points:
    post:
      tags: [viewer]
      summary: A cloud's points as the server reads them, as KITTI .bin bytes
      description: >
        The same bodies as POST /v1/detect (an upload, a multipart 'cloud' part, or JSON with "path"), and the same
        limits; the answer is float32 x, y, z, reflectance a point, so a .pcd or .ply shows exactly what the detector
        reads. The point count is in X-Voxeld-Points.
      parameters:
        - {name: cloud_format, in: query, schema: {type: string, enum: [bin, pcd, ply], default: bin}}
      requestBody:
        required: true
        content:
          application/octet-stream:
            schema: {type: string, format: binary}
          multipart/form-data:
            schema:
              type: object
              required: [cloud]
              properties:
                cloud: {type: string, format: binary}
          application/json:
            schema:
              type: object
              required: [path]
              properties:
                path: {type: string}
      responses:
        '200':
          description: The points
          headers:
            X-Voxeld-Points: {schema: {type: integer}}
          content:
            application/octet-stream:
              schema: {type: string, format: binary}
        '400': {$ref: '#/components/responses/Error'}
        '401': {$ref: '#/components/responses/Error'}
        '403': {$ref: '#/components/responses/Error'}
        '404': {$ref: '#/components/responses/Error'}
        '413': {$ref: '#/components/responses/Error'}
        '415': {$ref: '#/components/responses/Error'}
  /v1/models:
    get:
      tags: [models]
      summary: The served models (classes, config, memory), the default one, and the model directory's checkpoints
      responses:
        '200':
          description: The list
          content:
            application/json:
              schema: {$ref: '#/components/schemas/ModelList'}
        '401': {$ref: '#/components/responses/Error'}
  /v1/models/current:
    get:
      tags: [models]
      summary: The default model
      responses:
        '200':
          description: The model
          content:
            application/json:
              schema: {$ref: '#/components/schemas/ModelInfo'}
        '503': {$ref: '#/components/responses/Error'}
        '401': {$ref: '#/components/responses/Error'}
  /v1/models/load:
    post:
      tags: [models]
      summary: Load a checkpoint and serve it under a name (that name's old model, and every other, serves until then)
      security: [{bearer: []}]
      requestBody:
        required: true
        content:
          application/json:
            schema: {$ref: '#/components/schemas/LoadRequest'}
      responses:
        '200':
          description: The model now served
          content:
            application/json:
              schema: {$ref: '#/components/schemas/ModelInfo'}
        '400': {$ref: '#/components/responses/Error'}
        '401': {$ref: '#/components/responses/Error'}
        '403': {$ref: '#/components/responses/Error'}
        '404': {$ref: '#/components/responses/Error'}
        '409': {$ref: '#/components/responses/Error'}
        '415': {$ref: '#/components/responses/Error'}
        '422': {$ref: '#/components/responses/Error'}
  /v1/models/{name}:
    parameters:
      - {name: name, in: path, required: true, schema: {type: string, pattern: '^[A-Za-z0-9._-]{1,64}$'}}
    get:
      tags: [models]
      summary: One served model
      responses:
        '200':
          description: The model
          content:
            application/json:
              schema: {$ref: '#/components/schemas/ModelInfo'}
        '401': {$ref: '#/components/responses/Error'}
        '404': {$ref: '#/components/responses/Error'}
        '503': {$ref: '#/components/responses/Error'}
    delete:
      tags: [models]
      summary: Stop serving a model (requests already queued for it are answered; the others serve on)
      description: The default passes to the oldest other model. The last model loaded cannot be unloaded (409).
      security: [{bearer: []}]
      responses:
        '200':
          description: Unloaded
          content:
            application/json:
              schema:
                type: object
                required: [unloaded, default]
                properties:
                  unloaded: {type: string}
                  default: {type: string}
        '401': {$ref: '#/components/responses/Error'}
        '404': {$ref: '#/components/responses/Error'}
        '409': {$ref: '#/components/responses/Error'}
  /v1/detect:
    post:
      tags: [detection]
      summary: Detect objects in one point cloud
      description: >
        The body is a point cloud (application/octet-stream: a KITTI .bin, float32 x, y, z, reflectance, or a PCD /
        PLY file with cloud_format), a multipart upload with a 'cloud' part (its file name's .pcd or .ply says the
        format, anything else is a .bin; optional 'calib' and 'image' parts), or JSON naming a file under a data root. With a
        calibration the cloud is cropped to the camera's view and camera-frame fields are added. fov=full detects all
        around the sensor instead: the whole scan as four quarter-turn sectors, each seen as the model sees the view
        ahead, the boxes turned back into the sensor's frame and merged across the seams; with a calibration the
        cloud is then not cropped, and only the boxes in the camera's view carry camera fields (in_camera_view,
        camera_view_note). format=kitti answers KITTI result lines (the camera's view only, with either fov),
        format=png a picture (bird's-eye view, all around with fov=full, or the camera image with view=camera).
        The parameters may also be JSON fields of a path request.
      parameters:
        - {name: score_threshold, in: query, schema: {type: number, minimum: 0, maximum: 1}}
        - {name: nms_iou, in: query, schema: {type: number, minimum: 0, maximum: 1}}
        - {name: test_time_flip, in: query, schema: {type: boolean},
           description: "the cloud and its mirror image (y -> -y) in one batch, their boxes fused: a box both views
             find keeps the mean of the two, one found in one view only half its score (about twice the time)"}
        - {name: first_stage_only, in: query, schema: {type: boolean},
           description: "a two-stage model answers with its dense head's (RPN's) own boxes, skipping the RoI head"}
        - {name: fov, in: query, schema: {type: string, enum: [front, full], default: front},
           description: "front: the model's range ahead (or the camera's view); full: all around the sensor"}
        - {name: classes, in: query, schema: {type: string}, description: "comma-separated labels to keep"}
        - {name: model, in: query, schema: {type: string, pattern: '^[A-Za-z0-9._-]{1,64}$'},
           description: "a served model's name (GET /v1/models); default: the default model; 404 naming the models there"}
        - {name: calib_path, in: query, schema: {type: string}, description: "with an octet-stream body"}
        - {name: image_path, in: query, schema: {type: string}, description: "with an octet-stream body"}
        - {name: cloud_format, in: query, schema: {type: string, enum: [bin, pcd, ply], default: bin},
           description: "what an octet-stream body is"}
        - {name: format, in: query, schema: {type: string, enum: [json, kitti, png]}}
        - {name: view, in: query, schema: {type: string, enum: [bev, camera]}}
      requestBody:
        required: true
        content:
          application/octet-stream:
            schema: {type: string, format: binary}
          multipart/form-data:
            schema:
              type: object
              required: [cloud]
              properties:
                cloud: {type: string, format: binary}
                calib: {type: string, format: binary}
                image: {type: string, format: binary}
          application/json:
            schema: {$ref: '#/components/schemas/DetectPathRequest'}
      responses:
        '200':
          description: Detections
          content:
            application/json:
              schema: {$ref: '#/components/schemas/DetectResponse'}
            text/plain:
              schema: {type: string, description: "KITTI result lines (format=kitti)"}
            image/png:
              schema: {type: string, format: binary, description: "the picture (format=png)"}
        '400': {$ref: '#/components/responses/Error'}
        '401': {$ref: '#/components/responses/Error'}
        '403': {$ref: '#/components/responses/Error'}
        '404': {$ref: '#/components/responses/Error'}
        '413': {$ref: '#/components/responses/Error'}
        '414': {$ref: '#/components/responses/UriTooLong'}
        '415': {$ref: '#/components/responses/Error'}
        '422': {$ref: '#/components/responses/Error'}
        '503': {$ref: '#/components/responses/Error'}
  /v1/streams:
    get:
      tags: [tracking]
      summary: The tracking streams the server holds
      responses:
        '200':
          description: The streams
          content:
            application/json:
              schema: {$ref: '#/components/schemas/StreamList'}
        '401': {$ref: '#/components/responses/Error'}
  /v1/streams/{name}/frames:
    parameters:
      - {name: name, in: path, required: true, schema: {type: string, pattern: '^[A-Za-z0-9._-]{1,64}$'}}
    post:
      tags: [tracking]
      summary: Detect one scan of a stream and track it
      description: >
        Takes what /v1/detect takes (a cloud upload, multipart, or JSON naming a file; its detection options) and
        answers its detections, each with its track's id, velocity, age and hits. The first frame creates the
        stream with its tracker settings (association, max_misses, min_hits, birth_score, min_score, max_tracks,
        ego_motion); later frames must give the same settings or none (409 otherwise). A stream's frames are
        detected and tracked one at a time, in the order they take the stream; one with a timestamp that is not
        after the stream's last is refused (409). A stream with no frame for --stream-idle-seconds is dropped, and
        at most --max-streams are held (503). Every parameter may also be a JSON field of a path request (pose as
        a list of 12 or 16 numbers).
      parameters:
        - {name: timestamp, in: query, schema: {type: number},
           description: "seconds; without it, scans are taken 0.1 s apart"}
        - {name: pose, in: query, schema: {type: string},
           description: "the scan's LiDAR frame to a fixed world frame: 12 (3 x 4 [R | t]) or 16 (4 x 4) comma-separated numbers, row-major"}
        - {name: ego_motion, in: query, schema: {type: string, enum: [none, icp], default: none},
           description: "icp: each scan registered onto the stream's last (the scan is kept meanwhile, against the memory budget)"}
        - {name: association, in: query, schema: {type: string, enum: [mahalanobis, iou, distance, none], default: mahalanobis}}
        - {name: max_misses, in: query, schema: {type: integer, minimum: 0, maximum: 100, default: 2}}
        - {name: min_hits, in: query, schema: {type: integer, minimum: 1, maximum: 100, default: 1}}
        - {name: birth_score, in: query, schema: {type: number, minimum: 0, maximum: 1, default: 0.7}}
        - {name: min_score, in: query, schema: {type: number, minimum: 0, maximum: 1, default: 0.5}}
        - {name: max_tracks, in: query, schema: {type: integer, minimum: 1, maximum: 1024, default: 256}}
        - {name: score_threshold, in: query, schema: {type: number, minimum: 0, maximum: 1}}
        - {name: nms_iou, in: query, schema: {type: number, minimum: 0, maximum: 1}}
        - {name: test_time_flip, in: query, schema: {type: boolean}}
        - {name: first_stage_only, in: query, schema: {type: boolean}}
        - {name: fov, in: query, schema: {type: string, enum: [front, full], default: front}}
        - {name: classes, in: query, schema: {type: string}}
        - {name: model, in: query, schema: {type: string, pattern: '^[A-Za-z0-9._-]{1,64}$'}}
        - {name: calib_path, in: query, schema: {type: string}}
        - {name: cloud_format, in: query, schema: {type: string, enum: [bin, pcd, ply], default: bin}}
      requestBody:
        required: true
        content:
          application/octet-stream:
            schema: {type: string, format: binary}
          multipart/form-data:
            schema:
              type: object
              required: [cloud]
              properties:
                cloud: {type: string, format: binary}
                calib: {type: string, format: binary}
          application/json:
            schema: {$ref: '#/components/schemas/DetectPathRequest'}
      responses:
        '200':
          description: The scan's detections with their tracks
          content:
            application/json:
              schema: {$ref: '#/components/schemas/StreamFrameResponse'}
        '400': {$ref: '#/components/responses/Error'}
        '401': {$ref: '#/components/responses/Error'}
        '403': {$ref: '#/components/responses/Error'}
        '404': {$ref: '#/components/responses/Error'}
        '409': {$ref: '#/components/responses/Error'}
        '413': {$ref: '#/components/responses/Error'}
        '415': {$ref: '#/components/responses/Error'}
        '422': {$ref: '#/components/responses/Error'}
        '503': {$ref: '#/components/responses/Error'}
  /v1/streams/{name}:
    parameters:
      - {name: name, in: path, required: true, schema: {type: string, pattern: '^[A-Za-z0-9._-]{1,64}$'}}
    get:
      tags: [tracking]
      summary: One stream and its live tracks
      responses:
        '200':
          description: The stream
          content:
            application/json:
              schema: {$ref: '#/components/schemas/StreamState'}
        '401': {$ref: '#/components/responses/Error'}
        '404': {$ref: '#/components/responses/Error'}
    delete:
      tags: [tracking]
      summary: End a stream (whoever may send it frames may end it)
      responses:
        '200':
          description: Deleted
          content:
            application/json:
              schema:
                type: object
                required: [deleted]
                properties:
                  deleted: {type: string}
        '401': {$ref: '#/components/responses/Error'}
        '404': {$ref: '#/components/responses/Error'}
  /v1/jobs:
    post:
      tags: [jobs]
      summary: Start a train, eval or eval-tracking job
      description: >
        The job is recorded (SQLite in the state directory, or the PostgreSQL store of --jobs-db that every replica
        shares) and queued; at most --max-jobs run at once on each replica, each as child processes (simulate,
        train / detect, eval / track, eval-tracking) at a lower CPU priority with --job-threads threads. A replica
        claims the oldest queued job under a lease it renews; on a shared store a job whose replica stops goes back
        to the queue and resumes on any replica.
      security: [{bearer: []}]
      requestBody:
        required: true
        content:
          application/json:
            schema:
              oneOf:
                - {$ref: '#/components/schemas/TrainJobRequest'}
                - {$ref: '#/components/schemas/EvalJobRequest'}
                - {$ref: '#/components/schemas/TrackingJobRequest'}
      responses:
        '201':
          description: Accepted; Location names the job
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Job'}
        '400': {$ref: '#/components/responses/Error'}
        '401': {$ref: '#/components/responses/Error'}
        '403': {$ref: '#/components/responses/Error'}
        '404': {$ref: '#/components/responses/Error'}
        '409': {$ref: '#/components/responses/Error'}
        '415': {$ref: '#/components/responses/Error'}
        '422': {$ref: '#/components/responses/Error'}
        '429': {$ref: '#/components/responses/QueueFull'}
        '503': {$ref: '#/components/responses/Error'}
        '507': {$ref: '#/components/responses/StorageFull'}
    get:
      tags: [jobs]
      summary: All jobs, newest first
      parameters:
        - name: state
          in: query
          schema: {type: string, enum: [queued, running, succeeded, failed, cancelled, interrupted]}
      responses:
        '200':
          description: The jobs
          content:
            application/json:
              schema: {$ref: '#/components/schemas/JobList'}
        '400': {$ref: '#/components/responses/Error'}
        '401': {$ref: '#/components/responses/Error'}
  /v1/cluster:
    get:
      tags: [jobs]
      summary: The job store, the replicas alive and the jobs running under their leases
      description: >
        Every replica answers the same from the shared store. While a PostgreSQL store cannot be reached the job
        routes, this one among them, answer 503 (type unavailable) with Retry-After; detection is not affected.
      responses:
        '200':
          description: The cluster as the store sees it
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Cluster'}
        '401': {$ref: '#/components/responses/Error'}
  /v1/jobs/{id}:
    parameters: [{$ref: '#/components/parameters/JobId'}]
    get:
      tags: [jobs]
      summary: One job with its loss history and epochs (train) or its full AP report (eval)
      responses:
        '200':
          description: The job
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Job'}
        '401': {$ref: '#/components/responses/Error'}
        '404': {$ref: '#/components/responses/Error'}
    delete:
      tags: [jobs]
      summary: Cancel a job
      description: A queued job is cancelled at once (200); a running one checkpoints and stops (202).
      security: [{bearer: []}]
      responses:
        '200':
          description: Cancelled
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Job'}
        '202':
          description: Stopping
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Job'}
        '401': {$ref: '#/components/responses/Error'}
        '404': {$ref: '#/components/responses/Error'}
        '409': {$ref: '#/components/responses/Error'}
        '507': {$ref: '#/components/responses/StorageFull'}
  /v1/jobs/{id}/resume:
    parameters: [{$ref: '#/components/parameters/JobId'}]
    post:
      tags: [jobs]
      summary: Queue an interrupted, failed or cancelled job again (a train job continues from its checkpoint)
      security: [{bearer: []}]
      responses:
        '200':
          description: Queued again
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Job'}
        '401': {$ref: '#/components/responses/Error'}
        '404': {$ref: '#/components/responses/Error'}
        '409': {$ref: '#/components/responses/Error'}
        '429': {$ref: '#/components/responses/QueueFull'}
        '507': {$ref: '#/components/responses/StorageFull'}
  /v1/jobs/{id}/events:
    parameters: [{$ref: '#/components/parameters/JobId'}]
    get:
      tags: [jobs]
      summary: Server-sent events of the job's progress
      description: >
        An event 'job' (data is the Job as JSON) whenever the job changes, comment lines as keep-alives, and a last
        event 'end' when the job stops (succeeded, failed, cancelled or interrupted).
      responses:
        '200':
          description: The event stream
          content:
            text/event-stream:
              schema: {type: string}
        '401': {$ref: '#/components/responses/Error'}
        '404': {$ref: '#/components/responses/Error'}
  /v1/jobs/{id}/log:
    parameters: [{$ref: '#/components/parameters/JobId'}]
    get:
      tags: [jobs]
      summary: The job's log (the last 256 KiB)
      responses:
        '200':
          description: The commands run and what they printed
          content:
            text/plain:
              schema: {type: string}
        '401': {$ref: '#/components/responses/Error'}
        '404': {$ref: '#/components/responses/Error'}
  /v1/jobs/{id}/artifacts:
    parameters: [{$ref: '#/components/parameters/JobId'}]
    get:
      tags: [jobs]
      summary: The job's files (checkpoints, losses, plots, result files, the report)
      responses:
        '200':
          description: The files
          content:
            application/json:
              schema: {$ref: '#/components/schemas/ArtifactList'}
        '401': {$ref: '#/components/responses/Error'}
        '404': {$ref: '#/components/responses/Error'}
  /v1/jobs/{id}/artifacts/{name}:
    parameters:
      - {$ref: '#/components/parameters/JobId'}
      - {name: name, in: path, required: true, schema: {type: string}, description: "a name from the artifact list"}
    get:
      tags: [jobs]
      summary: One artifact
      responses:
        '200':
          description: The file
          content:
            application/octet-stream:
              schema: {type: string, format: binary}
            image/png:
              schema: {type: string, format: binary}
            application/json:
              schema:
                description: "A JSON file as the job wrote it: an object (report.json) or a list (steps.json)"
                oneOf: [{type: object}, {type: array}]
            text/plain:
              schema: {type: string}
            text/csv:
              schema: {type: string}
        '401': {$ref: '#/components/responses/Error'}
        '403': {$ref: '#/components/responses/Error'}
        '404': {$ref: '#/components/responses/Error'}
