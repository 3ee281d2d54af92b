"""The compile layer: how the renderer's pure functions are compiled and kept between
processes, applied once at the public boundary.

- `eager`: the public renderer functions as called eagerly (traced or not, decided once a
  call): compiled programs, kept traces, shape buckets;
- `kept`: traced programs kept on disk (`jp.kept_call`);
- `cache`: JAX's persistent compilation cache in a private folder (`jp.enable_cache`);
- `jit`: `jp.jit`, `jp.filter_jit` and their XLA options;
- `buckets`: the shape ladder and padding (`jp.bucket_size`, `jp.pad_mesh`, `jp.pad_scene`);
- `notice`: the one line a slow first compilation says on stderr;
- `versions`: installed package versions.

The pipeline (`jaxphong._raster`, `_shading`, `_lighting`, `_render`) imports nothing from
here. Importing this package imports nothing (`jaxphong --version` reads `versions`
without loading JAX).
"""
