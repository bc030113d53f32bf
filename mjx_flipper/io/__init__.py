"""Files and the machine: output directories written whole (`outdir`), the compile cache
(`cache`), OpenGL and video (`gl`, `video`), user plug-ins (`plugins`) and the config.json
schema's decoder (`schema`). Imports no other stage."""
