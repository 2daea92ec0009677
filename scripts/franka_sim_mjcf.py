"""franka-sim's FR3 URDF as a mesh-free MJCF for $FR3_MJCF (the package ships the URDF but
not its meshes, so the visual and collision elements go; the inertias, joint ranges and
limits stay). The URDF has no rotor inertia, and franka-sim drives the joints with an explicit
1 kHz servo (Kv 450 / 350 / 200 Nm s/rad) that MuJoCo integrates stably only while
dt * max eigenvalue(M^-1 Kv) < 2. With the Menagerie FR3's armature of 0.1 kg m^2 on every joint
that figure is 3.4 at franka-sim's own start pose (q2 = 0 lines joints 1 and 3 up, and turning
them against each other moves almost no mass): a small disturbance grows into a torque-
saturated chatter of joints 1 and 3 that runs the hand off in y against its commands and
survives the joint-space move home. Armature 0.3 on joints 1-4 and 0.2 on joints 5-7 brings
the figure to 1.27 at the start pose and 1.28 at worst over 3,000 random configurations
(franka-sim's MujocoFrankaSim stepped directly), and tests/tests/franka.rs's 20 reaching
episodes in a row then pass.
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
model.dof_armature[:] = [0.3, 0.3, 0.3, 0.3, 0.2, 0.2, 0.2]
tmp = os.path.join(out_dir, "fr3.xml.partial")
mujoco.mj_saveLastXML(tmp, model)
os.replace(tmp, os.path.join(out_dir, "fr3.xml"))
print(os.path.join(out_dir, "fr3.xml"), "with", model.nq, "joints")
