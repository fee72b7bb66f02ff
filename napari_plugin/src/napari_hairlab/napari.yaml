name: napari-hairlab
display_name: hairlab
contributions:
  commands:
    - id: napari-hairlab.read_session
      title: Open a hairlab session
      python_name: napari_hairlab._reader:get_reader
    - id: napari-hairlab.write_points
      title: Save hairlab points as CSV
      python_name: napari_hairlab._writer:write_points
    - id: napari-hairlab.sample
      title: Synthetic hair capture
      python_name: napari_hairlab._sample:make_sample_data
    - id: napari-hairlab.hairlab
      title: hairlab
      python_name: napari_hairlab._widgets:HairlabWidget
    - id: napari-hairlab.naming
      title: Name first-frame points
      python_name: napari_hairlab._widgets:NamingWidget
    - id: napari-hairlab.review
      title: Review tracks
      python_name: napari_hairlab._widgets:ReviewWidget
    - id: napari-hairlab.correct
      title: Correct tracks
      python_name: napari_hairlab._widgets:CorrectionWidget
    - id: napari-hairlab.pipeline
      title: Run the pipeline
      python_name: napari_hairlab._widgets:PipelineWidget
    - id: napari-hairlab.save
      title: Save names and corrections
      python_name: napari_hairlab._widgets:SaveWidget
    - id: napari-hairlab.view3d
      title: Open hairlab's 3D view
      python_name: napari_hairlab._widgets:View3DWidget
    - id: napari-hairlab.sync
      title: Cameras' time offsets from the hair
      python_name: napari_hairlab._sync:SyncWidget
  readers:
    - command: napari-hairlab.read_session
      filename_patterns: ["*", "*.toml"]
      accepts_directories: true
  writers:
    - command: napari-hairlab.write_points
      layer_types: ["points"]
      filename_extensions: [".csv"]
      display_name: hairlab CSV
  sample_data:
    - command: napari-hairlab.sample
      key: session
      display_name: Synthetic hair capture (8 cameras, 2 named)
  widgets:
    - command: napari-hairlab.hairlab
      display_name: hairlab
    - command: napari-hairlab.naming
      display_name: Name points
    - command: napari-hairlab.review
      display_name: Review
    - command: napari-hairlab.correct
      display_name: Correct
    - command: napari-hairlab.pipeline
      display_name: Run pipeline
    - command: napari-hairlab.save
      display_name: Save
    - command: napari-hairlab.view3d
      display_name: 3D view
    - command: napari-hairlab.sync
      display_name: Sync
