"""Numerical machinery under the model, independent of it: C code generation and its cache
(``codegen``), the ROS2 integrator and its CVODES reference (``integrators``), call-site
derivatives of external property calls (``site_jacobian``), lane-parallel compiled maps
(``simd_map``) and zero-copy evaluation buffers (``buffers``). Nothing here imports the
plant, the properties or the env; the helium kernel registers itself where it plugs in
(``codegen.register_linked_library``, ``simd_map.register_lane_calls``)."""
