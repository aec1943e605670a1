openapi: 3.0.3
info:
  title: voxeld
  version: 0.1.0
  description: >
    LiDAR 3D object detection (VoxelNet) over HTTP. Boxes are [x, y, z, dx, dy, dz, heading] in the LiDAR frame
    (x forward, y left, z up, metres; heading about +z). Every failure is a JSON Error with the status below.
servers:
  - url: http://127.0.0.1:8080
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
                     unsupported_media_type, unprocessable, unavailable, internal]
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
    Timings:
      type: object
      required: [voxelize, vfe, backbone_3d, backbone_2d, dense_head, postprocess, total]
      properties:
        voxelize: {type: number}
        vfe: {type: number}
        backbone_3d: {type: number}
        backbone_2d: {type: number}
        dense_head: {type: number}
        postprocess: {type: number}
        total: {type: number}
    DetectResponse:
      type: object
      required: [detections, num_points, timings_ms, model]
      properties:
        detections:
          type: array
          items: {$ref: '#/components/schemas/Detection'}
        num_points: {type: integer}
        timings_ms: {$ref: '#/components/schemas/Timings'}
        model: {type: string, description: checksum of the checkpoint that answered}
    DetectPathRequest:
      type: object
      required: [path]
      properties:
        path: {type: string, description: a .bin, .pcd or .ply file under one of the server's data roots}
        calib_path: {type: string, description: a KITTI calib file under a data root}
        score_threshold: {type: number}
    ModelInfo:
      type: object
      required: [path, checksum, config_name, config, classes, point_range, epochs_trained, notes]
      properties:
        path: {type: string}
        checksum: {type: string}
        config_name: {type: string}
        config: {type: string, description: the checkpoint's full config (key = value lines)}
        classes: {type: array, items: {type: string}}
        point_range: {type: array, items: {type: number}, minItems: 6, maxItems: 6}
        epochs_trained: {type: integer}
        notes: {type: string}
    ModelList:
      type: object
      required: [models, current]
      properties:
        models:
          type: array
          items:
            type: object
            required: [name, path]
            properties:
              name: {type: string}
              path: {type: string}
        current: {type: string, nullable: true}
    LoadRequest:
      type: object
      properties:
        name: {type: string, description: a checkpoint in the model directory}
        path: {type: string, description: a checkpoint under a data root}
  responses:
    Error:
      description: An error
      content:
        application/json:
          schema: {$ref: '#/components/schemas/Error'}
paths:
  /health:
    get:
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
      summary: Readiness (503 until a model is loaded and warmed up)
      responses:
        '200':
          description: Ready
          content:
            application/json:
              schema:
                type: object
                required: [status, model]
                properties:
                  status: {type: string, enum: [ready]}
                  model: {type: string}
        '503': {$ref: '#/components/responses/Error'}
  /metrics:
    get:
      summary: Prometheus text metrics
      responses:
        '200':
          description: Metrics in the Prometheus text format
          content:
            text/plain:
              schema: {type: string}
  /openapi.yaml:
    get:
      summary: This document
      responses:
        '200':
          description: OpenAPI 3
          content:
            application/yaml:
              schema: {type: string}
  /v1/models:
    get:
      summary: Checkpoints in the model directory and the one served
      responses:
        '200':
          description: The list
          content:
            application/json:
              schema: {$ref: '#/components/schemas/ModelList'}
  /v1/models/current:
    get:
      summary: The served model
      responses:
        '200':
          description: The model
          content:
            application/json:
              schema: {$ref: '#/components/schemas/ModelInfo'}
        '503': {$ref: '#/components/responses/Error'}
  /v1/models/load:
    post:
      summary: Load a checkpoint and swap it in atomically (the old model serves until then)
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
        '422': {$ref: '#/components/responses/Error'}
  /v1/detect:
    post:
      summary: Detect objects in one point cloud
      description: >
        The body is a KITTI .bin (float32 x, y, z, reflectance; application/octet-stream), a multipart upload with a
        'cloud' part (and an optional 'calib' part), or JSON naming a file under a data root. With a calibration the
        cloud is cropped to the camera's view and camera-frame fields are added.
      parameters:
        - {name: score_threshold, in: query, schema: {type: number}}
        - {name: calib_path, in: query, schema: {type: string}, description: with an octet-stream body}
        - {name: format, in: query, schema: {type: string, enum: [json, kitti]}, description: kitti returns result lines}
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
          description: Detections
          content:
            application/json:
              schema: {$ref: '#/components/schemas/DetectResponse'}
            text/plain:
              schema: {type: string, description: KITTI result lines (format=kitti)}
        '400': {$ref: '#/components/responses/Error'}
        '403': {$ref: '#/components/responses/Error'}
        '404': {$ref: '#/components/responses/Error'}
        '413': {$ref: '#/components/responses/Error'}
        '415': {$ref: '#/components/responses/Error'}
        '422': {$ref: '#/components/responses/Error'}
        '503': {$ref: '#/components/responses/Error'}
