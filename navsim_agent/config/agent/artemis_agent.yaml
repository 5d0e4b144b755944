# ARTEMIS as a NAVSIM agent. Put this folder on hydra's search path and set one of bundle / url:
#   'hydra.searchpath=[pkg://navsim.planning.script.config.common,pkg://artemis.navsim_agent.config]'
#   agent=artemis_agent agent.bundle=/path/to/bundle      (in-process, onnxruntime)
#   agent=artemis_agent agent.url=http://127.0.0.1:8000   (a running `artemis serve`)
_target_: artemis.navsim_agent.ArtemisAgent
_convert_: 'all'

bundle: null        # bundle folder (manifest.json and the ONNX graphs)
url: null           # base URL of a running artemis service
api_key: null       # the service's API key, if it has one
timeout_s: 30.0     # per request, service mode
image_format: PNG   # cameras to the service: PNG (lossless) or JPEG (smaller)
threads: null       # bundle mode: onnxruntime intra-op threads (null: the runtime's choice)
provider: auto      # bundle mode: auto, cpu or openvino
precision: auto     # bundle mode: auto, fp32 or bf16

trajectory_sampling:
  _target_: nuplan.planning.simulation.trajectory.trajectory_sampling.TrajectorySampling
  _convert_: 'all'
  time_horizon: 4
  interval_length: 0.5
