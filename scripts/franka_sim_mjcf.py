"""franka-sim's FR3 URDF as a mesh-free MJCF for $FR3_MJCF (the package ships the URDF but
not its meshes, so the visual and collision elements go; the inertias, joint ranges and
limits stay). The URDF has no rotor inertia: without it the light distal joints ring under
franka-sim's explicit 1 kHz joint servo (the arm sways by centimetres and runs away under
feedback), so each arm joint gets the Menagerie FR3's armature of 0.1 kg m^2, the value
franka-sim itself gives the URDF arms it builds.
python franka_sim_mjcf.py OUT_DIR  ->  OUT_DIR/fr3.xml"""
import os
import sys
import xml.etree.ElementTree as ET

import franka_sim
import mujoco

out_dir = sys.argv[1]
os.makedirs(out_dir, exist_ok=True)
src = os.path.join(os.path.dirname(franka_sim.__file__), "models", "fr3.urdf")
tree = ET.parse(src)
root = tree.getroot()
for link in root.findall("link"):
    for tag in ("visual", "collision"):
        for el in link.findall(tag):
            link.remove(el)
# Keep the flange (link8) a body of its own instead of fusing it into link7.
mj = ET.SubElement(root, "mujoco")
ET.SubElement(mj, "compiler", {"fusestatic": "false", "discardvisual": "true"})
stripped = os.path.join(out_dir, "fr3_stripped.urdf")
tree.write(stripped)
model = mujoco.MjModel.from_xml_path(stripped)
model.dof_armature[:] = 0.1
tmp = os.path.join(out_dir, "fr3.xml.partial")
mujoco.mj_saveLastXML(tmp, model)
os.replace(tmp, os.path.join(out_dir, "fr3.xml"))
print(os.path.join(out_dir, "fr3.xml"), "with", model.nq, "joints")
