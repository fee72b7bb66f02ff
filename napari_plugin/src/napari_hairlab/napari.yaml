name: napari-hairlab
display_name: hairlab
contributions:
  commands:
    - id: napari-hairlab.read_session
      title: Open a hairlab session
      python_name: napari_hairlab._reader:get_reader
  readers:
    - command: napari-hairlab.read_session
      filename_patterns: ["*", "*.toml"]
      accepts_directories: true
