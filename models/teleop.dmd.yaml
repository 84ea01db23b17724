# Simulation scene: Panda + forceps end-effector, laryngoscope and vocal-fold phantom.
# Requires the package map to know uadt_drake_models (models/package.xml).
# The moving jaw (forceps_jaw.sdf) and its revolute joint `jaw` are added in code.
directives:
- add_model:
    name: panda
    file: package://uadt_drake_models/panda/panda_arm.urdf
- add_weld:
    parent: world
    child: panda::panda_link0
- add_model:
    name: forceps_ee
    file: package://uadt_drake_models/forceps/forceps_ee.sdf
- add_weld:
    parent: panda::panda_link8
    child: forceps_ee::ee_structure
- add_model:
    name: laryngoscope
    file: package://uadt_drake_models/scene/laryngoscope.sdf
# Laryngoscope x axis (the lumen) points down into the patient, tilted 73 deg from horizontal.
- add_weld:
    parent: world
    child: laryngoscope::entrance
    X_PC:
      translation: [0.55, 0.0, 0.35]
      rotation: !Rpy { deg: [0.0, 73.0, 0.0] }
- add_model:
    name: vocal_fold_phantom
    file: package://uadt_drake_models/scene/vocal_fold_phantom.sdf
# Phantom surface 2 cm past the distal end of the laryngoscope, on its axis.
- add_weld:
    parent: laryngoscope::distal_end
    child: vocal_fold_phantom::surface
    X_PC:
      translation: [0.02, 0.0, 0.0]
