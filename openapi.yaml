openapi: 3.1.0
info:
  title: crossgen
  description: 'Cross fields, SDF meshes and quad meshes for uploaded meshes and point clouds.


    Create a job with `POST /v1/jobs` (multipart upload), poll `GET /v1/jobs/{id}` until

    `status` is `succeeded`, then download `artifacts[].url`. With API keys configured,

    send `Authorization: Bearer <key>`; each key sees only its own jobs.

    '
  version: 0.1.0
paths:
  /v1/jobs:
    post:
      tags:
      - jobs
      summary: Create Job
      description: Queue a reconstruction job for an uploaded mesh or point cloud (202 + the job).
      operationId: jobs-create_job
      security:
      - HTTPBearer: []
      parameters:
      - name: Idempotency-Key
        in: header
        required: false
        schema:
          anyOf:
          - type: string
            minLength: 1
            maxLength: 200
          - type: 'null'
          description: a retry with the same key and body returns the first job
          title: Idempotency-Key
        description: a retry with the same key and body returns the first job
      requestBody:
        required: true
        content:
          multipart/form-data:
            schema:
              $ref: '#/components/schemas/Body_jobs-create_job'
      responses:
        '202':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/JobPublic'
        '404':
          description: no such job (or not yours)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: API key missing or wrong
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '409':
          description: Idempotency-Key reused with another request
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '413':
          description: upload above the size limit
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '415':
          description: upload format not recognised
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: invalid upload or options (the reason is given)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '429':
          description: queue full; retry after Retry-After seconds
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
    get:
      tags:
      - jobs
      summary: List Jobs
      description: The caller's jobs, newest first, one page at a time.
      operationId: jobs-list_jobs
      security:
      - HTTPBearer: []
      parameters:
      - name: limit
        in: query
        required: false
        schema:
          type: integer
          maximum: 100
          minimum: 1
          default: 20
          title: Limit
      - name: offset
        in: query
        required: false
        schema:
          type: integer
          maximum: 1000000
          minimum: 0
          default: 0
          title: Offset
      - name: status
        in: query
        required: false
        schema:
          anyOf:
          - $ref: '#/components/schemas/JobStatus'
          - type: 'null'
          title: Status
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/JobsPublic'
        '404':
          description: no such job (or not yours)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: API key missing or wrong
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: Validation Error
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/HTTPValidationError'
  /v1/generate:
    post:
      tags:
      - jobs
      summary: Create Generate Job
      description: Queue a generation job from a sketch; 503 while ``crossgen.generate`` is not installed.
      operationId: jobs-create_generate_job
      security:
      - HTTPBearer: []
      parameters:
      - name: Idempotency-Key
        in: header
        required: false
        schema:
          anyOf:
          - type: string
            minLength: 1
            maxLength: 200
          - type: 'null'
          description: a retry with the same key and body returns the first job
          title: Idempotency-Key
        description: a retry with the same key and body returns the first job
      requestBody:
        required: true
        content:
          multipart/form-data:
            schema:
              $ref: '#/components/schemas/Body_jobs-create_generate_job'
      responses:
        '202':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/JobPublic'
        '404':
          description: no such job (or not yours)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: API key missing or wrong
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '409':
          description: Idempotency-Key reused with another request
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '413':
          description: upload above the size limit
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '415':
          description: upload format not recognised
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: invalid upload or options (the reason is given)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '429':
          description: queue full; retry after Retry-After seconds
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: generation unavailable
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
  /v1/jobs/{job_id}:
    get:
      tags:
      - jobs
      summary: Get Job
      description: Status, stage, progress, timings, error and artifact links of one job.
      operationId: jobs-get_job
      security:
      - HTTPBearer: []
      parameters:
      - name: job_id
        in: path
        required: true
        schema:
          type: string
          pattern: ^j[0-9a-f]{24}$
          description: job id from the create call
          title: Job Id
        description: job id from the create call
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/JobPublic'
        '404':
          description: no such job (or not yours)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: API key missing or wrong
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: Validation Error
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/HTTPValidationError'
    delete:
      tags:
      - jobs
      summary: Delete Job
      description: Delete a job with its upload and artifacts (a running job must be cancelled first).
      operationId: jobs-delete_job
      security:
      - HTTPBearer: []
      parameters:
      - name: job_id
        in: path
        required: true
        schema:
          type: string
          pattern: ^j[0-9a-f]{24}$
          description: job id from the create call
          title: Job Id
        description: job id from the create call
      responses:
        '204':
          description: Successful Response
        '404':
          description: no such job (or not yours)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: API key missing or wrong
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '409':
          description: job is running
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: Validation Error
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/HTTPValidationError'
  /v1/jobs/{job_id}/artifacts/{name}:
    get:
      tags:
      - jobs
      summary: Get Artifact
      description: Download one artifact of a succeeded job (names from a fixed set).
      operationId: jobs-get_artifact
      security:
      - HTTPBearer: []
      parameters:
      - name: job_id
        in: path
        required: true
        schema:
          type: string
          pattern: ^j[0-9a-f]{24}$
          description: job id from the create call
          title: Job Id
        description: job id from the create call
      - name: name
        in: path
        required: true
        schema:
          enum:
          - cross_field.npz
          - sdf_mesh.ply
          - quad_mesh.obj
          - report.json
          - preview_field.png
          - preview_quad.png
          type: string
          title: Name
      responses:
        '200':
          description: Successful Response
          content:
            application/octet-stream: {}
        '404':
          description: no such job (or not yours)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: API key missing or wrong
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: Validation Error
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/HTTPValidationError'
  /v1/jobs/{job_id}/cancel:
    post:
      tags:
      - jobs
      summary: Cancel Job
      description: Cancel a queued job at once, or ask the worker to stop a running one.
      operationId: jobs-cancel_job
      security:
      - HTTPBearer: []
      parameters:
      - name: job_id
        in: path
        required: true
        schema:
          type: string
          pattern: ^j[0-9a-f]{24}$
          description: job id from the create call
          title: Job Id
        description: job id from the create call
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/JobPublic'
        '404':
          description: no such job (or not yours)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: API key missing or wrong
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '409':
          description: job already finished
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Problem'
        '422':
          description: Validation Error
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/HTTPValidationError'
  /healthz:
    get:
      tags:
      - health
      summary: Healthz
      description: The process answers.
      operationId: health-healthz
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Health'
  /readyz:
    get:
      tags:
      - health
      summary: Readyz
      description: Ready when the queue answers and, with ``CROSSGEN_REQUIRE_MODEL``, a model is found.
      operationId: health-readyz
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Ready'
        '503':
          description: Service Unavailable
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Ready'
  /metrics:
    get:
      tags:
      - health
      summary: Metrics
      description: 'Prometheus metrics: ``crossgen_jobs{state}``, queue depth, stage durations.'
      operationId: health-metrics
      responses:
        '200':
          description: Prometheus text format
          content:
            text/plain: {}
components:
  schemas:
    Artifact:
      properties:
        name:
          type: string
          enum:
          - cross_field.npz
          - sdf_mesh.ply
          - quad_mesh.obj
          - report.json
          - preview_field.png
          - preview_quad.png
          title: Name
        bytes:
          type: integer
          title: Bytes
        url:
          type: string
          title: Url
      type: object
      required:
      - name
      - bytes
      - url
      title: Artifact
      description: One downloadable output of a succeeded job.
    Body_jobs-create_generate_job:
      properties:
        file:
          type: string
          format: binary
          contentMediaType: application/octet-stream
          title: File
          description: sketch image (PNG or JPEG)
        target_faces:
          type: integer
          maximum: 1000000.0
          minimum: 0.0
          title: Target Faces
          default: 4000
        seed:
          type: integer
          maximum: 2147483647.0
          minimum: 0.0
          title: Seed
          default: 0
        steps:
          type: integer
          maximum: 200.0
          minimum: 1.0
          title: Steps
          description: DDIM steps per stage
          default: 20
        guidance:
          type: number
          maximum: 20.0
          minimum: 0.0
          title: Guidance
          default: 2.0
        previews:
          type: boolean
          title: Previews
          description: render the preview PNGs
          default: true
      type: object
      required:
      - file
      title: Body_jobs-create_generate_job
    Body_jobs-create_job:
      properties:
        file:
          type: string
          format: binary
          contentMediaType: application/octet-stream
          title: File
          description: mesh (OBJ PLY OFF STL GLB) or point cloud
        field:
          type: string
          enum:
          - auto
          - learned
          - classical
          title: Field
          default: auto
        surface:
          type: string
          enum:
          - auto
          - sdf
          - input
          title: Surface
          default: auto
        target_faces:
          type: integer
          maximum: 1000000.0
          minimum: 0.0
          title: Target Faces
          description: 0 skips quads
          default: 10000
        points:
          type: integer
          maximum: 2000000.0
          minimum: 1000.0
          title: Points
          default: 150000
        seed:
          type: integer
          maximum: 2147483647.0
          minimum: 0.0
          title: Seed
          default: 0
        previews:
          type: boolean
          title: Previews
          description: render the preview PNGs
          default: true
      type: object
      required:
      - file
      title: Body_jobs-create_job
    HTTPValidationError:
      properties:
        detail:
          items:
            $ref: '#/components/schemas/ValidationError'
          type: array
          title: Detail
      type: object
      title: HTTPValidationError
    Health:
      properties:
        status:
          type: string
          const: ok
          title: Status
      type: object
      required:
      - status
      title: Health
      description: Liveness.
    JobError:
      properties:
        code:
          type: string
          title: Code
          description: invalid_input, internal_error, timeout, worker_lost, cancelled, artifact_too_large
            or input_missing
        message:
          type: string
          title: Message
      type: object
      required:
      - code
      - message
      title: JobError
      description: Why a job failed or was cancelled.
    JobInput:
      properties:
        name:
          type: string
          title: Name
          description: file name given by the client
        format:
          type: string
          title: Format
          description: format recognised from the content, e.g. ply, obj, npy
        bytes:
          type: integer
          title: Bytes
      type: object
      required:
      - name
      - format
      - bytes
      title: JobInput
      description: The upload a job works on.
    JobLinks:
      properties:
        self:
          type: string
          title: Self
        cancel:
          type: string
          title: Cancel
      type: object
      required:
      - self
      - cancel
      title: JobLinks
      description: URLs of the job's resources.
    JobPublic:
      properties:
        id:
          type: string
          title: Id
        kind:
          type: string
          enum:
          - reconstruct
          - generate
          title: Kind
        status:
          $ref: '#/components/schemas/JobStatus'
        stage:
          type: string
          title: Stage
          description: 'current pipeline stage: load ... write, done, queued'
        progress:
          type: number
          maximum: 1.0
          minimum: 0.0
          title: Progress
        attempts:
          type: integer
          title: Attempts
        cancel_requested:
          type: boolean
          title: Cancel Requested
          description: a cancel was asked while the job runs
        created_at:
          type: string
          format: date-time
          title: Created At
        started_at:
          anyOf:
          - type: string
            format: date-time
          - type: 'null'
          title: Started At
        finished_at:
          anyOf:
          - type: string
            format: date-time
          - type: 'null'
          title: Finished At
        timings:
          additionalProperties:
            type: number
          type: object
          title: Timings
          description: seconds per stage, queued_s and total_s
        error:
          anyOf:
          - $ref: '#/components/schemas/JobError'
          - type: 'null'
        input:
          $ref: '#/components/schemas/JobInput'
        options:
          additionalProperties:
            anyOf:
            - type: string
            - type: integer
            - type: number
            - type: boolean
            - type: 'null'
          type: object
          title: Options
        artifacts:
          items:
            $ref: '#/components/schemas/Artifact'
          type: array
          title: Artifacts
        links:
          $ref: '#/components/schemas/JobLinks'
      type: object
      required:
      - id
      - kind
      - status
      - stage
      - progress
      - attempts
      - cancel_requested
      - created_at
      - started_at
      - finished_at
      - timings
      - error
      - input
      - options
      - artifacts
      - links
      title: JobPublic
      description: A job as the API shows it.
    JobStatus:
      type: string
      enum:
      - queued
      - running
      - succeeded
      - failed
      - cancelled
      title: JobStatus
      description: Lifecycle state of a job.
    JobsPublic:
      properties:
        items:
          items:
            $ref: '#/components/schemas/JobPublic'
          type: array
          title: Items
        total:
          type: integer
          title: Total
        limit:
          type: integer
          title: Limit
        offset:
          type: integer
          title: Offset
      type: object
      required:
      - items
      - total
      - limit
      - offset
      title: JobsPublic
      description: A page of jobs, newest first.
    Problem:
      properties:
        detail:
          type: string
          title: Detail
      type: object
      required:
      - detail
      title: Problem
      description: An error response.
    Ready:
      properties:
        ready:
          type: boolean
          title: Ready
        queue:
          type: string
          title: Queue
        checks:
          additionalProperties:
            type: string
          type: object
          title: Checks
        model:
          anyOf:
          - additionalProperties:
              anyOf:
              - type: string
              - type: integer
              - type: number
              - type: boolean
              - type: 'null'
            type: object
          - type: 'null'
          title: Model
      type: object
      required:
      - ready
      - queue
      - checks
      - model
      title: Ready
      description: 'Readiness: the queue answers and, when required, a model is found.'
    ValidationError:
      properties:
        loc:
          items:
            anyOf:
            - type: string
            - type: integer
          type: array
          title: Location
        msg:
          type: string
          title: Message
        type:
          type: string
          title: Error Type
        input:
          title: Input
        ctx:
          type: object
          title: Context
      type: object
      required:
      - loc
      - msg
      - type
      title: ValidationError
  securitySchemes:
    HTTPBearer:
      type: http
      description: an API key, when the server requires keys
      scheme: bearer
