# The Python reference of `bench perception`: the same ONNX file through onnxruntime's Python API, batch 1, the
# same threads, the session's one feature output; prints one JSON line (p50, mean and min ms).
#
#   python ort_reference.py MODEL.onnx OUTPUT CALLS THREADS agent|default ENGINE OPENVINO_PLUGIN
#
# "agent" = the agent's session settings (batch fixed to 1, no spinning; for OpenVINO the agent's load_config);
# "default" = onnxruntime's defaults (dynamic batch, spinning threads; for OpenVINO the plugin's defaults).
import json, sys, time
import numpy as np
import onnxruntime as ort

path, output, calls, threads, mode = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), sys.argv[5]
execution, plugin = sys.argv[6], sys.argv[7]
opts = ort.SessionOptions()
opts.intra_op_num_threads = threads
opts.inter_op_num_threads = 1
opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
if mode == "agent":
    opts.add_free_dimension_override_by_name("batch_size", 1)
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
providers = ["CPUExecutionProvider"]
if execution.startswith("openvino"):
    ort.register_execution_provider_library("openvino", plugin)
    device = next(d for d in ort.get_ep_devices()
                  if d.ep_name == "OpenVINOExecutionProvider" and d.ep_metadata.get("ov_device") == "CPU")
    ov = {}
    if mode == "agent":
        # The agent's settings (vision crate, graph.rs: openvino_options).
        cpu = {"INFERENCE_PRECISION_HINT": execution.split("-")[1], "PERFORMANCE_HINT": "LATENCY",
               "NUM_STREAMS": "1", "INFERENCE_NUM_THREADS": str(threads), "ENABLE_CPU_PINNING": "NO"}
        ov = {"load_config": json.dumps({"CPU": cpu})}
    opts.add_provider_for_devices([device], ov)
    providers = None
sess = ort.InferenceSession(path, opts, providers=providers)
x = np.random.default_rng(0).standard_normal((1, 3, 224, 224), dtype=np.float32)
ms = []
for i in range(calls + 2):
    t = time.perf_counter()
    sess.run([output], {"input_image": x})
    if i >= 2:
        ms.append((time.perf_counter() - t) * 1e3)
ms.sort()
print(json.dumps({"p50_ms": ms[len(ms) // 2], "mean_ms": sum(ms) / len(ms), "min_ms": ms[0]}))
