name: napari-hairlab
display_name: hairlab
contributions:
  commands:
    - id: napari-hairlab.read_session
      title: Open a hairlab session
      python_name: napari_hairlab._reader:get_reader
    - id: napari-hairlab.view3d
      title: Open hairlab's 3D view
      python_name: napari_hairlab._widgets:View3DWidget
  readers:
    - command: napari-hairlab.read_session
      filename_patterns: ["*", "*.toml"]
      accepts_directories: true
  widgets:
    - command: napari-hairlab.view3d
      display_name: 3D view
