# npe2 plugin manifest for wellcomposed.
# Installed as wellcomposed/napari.yaml (src/wellcomposed/napari.yaml is a
# symlink to this file) and advertised through the `napari.manifest` entry
# point in pyproject.toml.  Check with:  npe2 validate wellcomposed
name: wellcomposed
display_name: wellcomposed
contributions:
  commands:
    - id: wellcomposed.repair_widget
      title: Well-composed repair
      python_name: wellcomposed.napari._widget:RepairWidget
    - id: wellcomposed.get_reader
      title: Read NIfTI (.nii, .nii.gz) and 3D Slicer .seg.nrrd keeping the geometry
      python_name: wellcomposed.napari._io:napari_get_reader
    - id: wellcomposed.write_nifti
      title: Write NIfTI (.nii, .nii.gz) with the original affine, header and dtype
      python_name: wellcomposed.napari._io:write_nifti
    - id: wellcomposed.write_seg_nrrd
      title: Write a 3D Slicer segmentation (.seg.nrrd) with the segment names and colours
      python_name: wellcomposed.napari._io:write_seg_nrrd
    - id: wellcomposed.write_seg_nrrd_layers
      title: Write several Labels layers as the layers of one 3D Slicer segmentation (.seg.nrrd)
      python_name: wellcomposed.napari._io:write_seg_nrrd_layers
    - id: wellcomposed.sample_tissue
      title: Load the ICBM152 tissue segmentation
      python_name: wellcomposed.napari._io:sample_tissue
    - id: wellcomposed.sample_phantom
      title: Load a noisy binary phantom
      python_name: wellcomposed.napari._io:sample_phantom
    - id: wellcomposed.sample_parcellation
      title: Load an atlas-like parcellation (200 labels)
      python_name: wellcomposed.napari._io:sample_parcellation
    - id: wellcomposed.sample_parcellation_84
      title: Load an atlas-like parcellation (84 labels)
      python_name: wellcomposed.napari._io:sample_parcellation_84
  widgets:
    - command: wellcomposed.repair_widget
      display_name: Well-composed repair
  readers:
    - command: wellcomposed.get_reader
      filename_patterns: ["*.nii", "*.nii.gz", "*.seg.nrrd"]
      accepts_directories: false
  writers:
    - command: wellcomposed.write_nifti
      layer_types: ["labels"]
      filename_extensions: [".nii.gz", ".nii"]
      display_name: NIfTI (wellcomposed)
    - command: wellcomposed.write_nifti
      layer_types: ["image"]
      filename_extensions: [".nii.gz", ".nii"]
      display_name: NIfTI (wellcomposed)
    - command: wellcomposed.write_seg_nrrd
      layer_types: ["labels"]
      filename_extensions: [".seg.nrrd"]
      display_name: 3D Slicer segmentation (wellcomposed)
    - command: wellcomposed.write_seg_nrrd_layers
      layer_types: ["labels{2,64}"]
      filename_extensions: [".seg.nrrd"]
      display_name: 3D Slicer segmentation, one file layer per Labels layer (wellcomposed)
  sample_data:
    - key: tissue
      display_name: Brain tissue segmentation (ICBM152, 4 labels)
      command: wellcomposed.sample_tissue
    - key: phantom
      display_name: Noisy binary phantom (64³)
      command: wellcomposed.sample_phantom
    - key: parcellation
      display_name: Atlas-like parcellation of the brain (200 labels, names and colours)
      command: wellcomposed.sample_parcellation
    - key: parcellation84
      display_name: Atlas-like parcellation of the brain (84 labels, names and colours)
      command: wellcomposed.sample_parcellation_84
