<mujoco model="train-0-0002">
  <compiler angle="radian" inertiafromgeom="auto" />
  <option timestep="0.005">
    <flag filterparent="disable" />
  </option>
  <default>
    <joint damping="1" stiffness="1" armature="1" limited="true" solimplimit="0 0.99 0.01" />
    <geom condim="3" friction="0.7 0.1 0.1" material="self" />
    <motor ctrlrange="-1 1" ctrllimited="true" />
  </default>
  <asset>
    <material name="self" rgba=".7 .5 .3 1" />
  </asset>
  <worldbody>
    <body name="torso/0" pos="0.0 0.0 0.797487374" quat="1.0 0.0 0.0 0.0">
      <freejoint name="root" />
      <geom name="torso/0" type="sphere" size="0.1" pos="0.0 0.0 0.0" quat="1.0 0.0 0.0 0.0" density="500.0" friction="0.7 0.1 0.1" />
      <body name="limb/0" pos="0.05 -0.05 -0.070710678119" quat="1.0 0.0 0.0 0.0">
        <joint name="limbx/0" type="hinge" axis="0.853553390594 0.146446609406 0.5" pos="-0.025 0.025 0.035355339059" damping="1.0" stiffness="1.0" armature="1.0" range="0.0 0.7853981633974483" />
        <joint name="limby/0" type="hinge" axis="0.146446609406 0.853553390594 -0.5" pos="-0.025 0.025 0.035355339059" damping="1.0" stiffness="1.0" armature="1.0" range="0.0 0.5235987755982988" />
        <geom name="limb/0" type="capsule" size="0.05 0.225" pos="0.1125 -0.1125 -0.159099025767" quat="0.382683432365 0.653281482438 0.653281482438 0.0" density="500.0" friction="0.7 0.1 0.1" />
      </body>
      <body name="limb/1" pos="0.05 0.05 -0.070710678119" quat="1.0 0.0 0.0 0.0">
        <joint name="limbx/1" type="hinge" axis="0.853553390594 -0.146446609406 0.5" pos="-0.025 -0.025 0.035355339059" damping="1.0" stiffness="1.0" armature="1.0" range="0.0 0.7853981633974483" />
        <joint name="limby/1" type="hinge" axis="-0.146446609406 0.853553390594 0.5" pos="-0.025 -0.025 0.035355339059" damping="1.0" stiffness="1.0" armature="1.0" range="0.0 0.5235987755982988" />
        <geom name="limb/1" type="capsule" size="0.05 0.225" pos="0.1125 0.1125 -0.159099025767" quat="0.382683432365 -0.653281482438 0.653281482438 0.0" density="500.0" friction="0.7 0.1 0.1" />
      </body>
      <body name="limb/2" pos="-0.070710678119 0.0 -0.070710678119" quat="1.0 0.0 0.0 0.0">
        <joint name="limby/2" type="hinge" axis="0.0 1.0 0.0" pos="0.035355339059 0.0 0.035355339059" damping="1.0" stiffness="1.0" armature="1.0" range="0.0 0.7853981633974483" />
        <geom name="limb/2" type="capsule" size="0.05 0.125" pos="-0.088388347648 0.0 -0.088388347648" quat="0.382683432365 0.0 -0.923879532511 0.0" density="500.0" friction="0.7 0.1 0.1" />
        <body name="limb/3" pos="-0.106066017178 0.035355339059 -0.141421356237" quat="1.0 0.0 0.0 0.0">
          <joint name="limbx/3" type="hinge" axis="1.0 0.0 0.0" pos="0.0 -0.035355339059 0.035355339059" damping="1.0" stiffness="1.0" armature="1.0" range="0.0 1.0471975511965976" />
          <geom name="limb/3" type="capsule" size="0.05 0.225" pos="0.0 0.159099025767 -0.159099025767" quat="0.382683432365 -0.923879532511 0.0 0.0" density="500.0" friction="0.7 0.1 0.1" />
        </body>
        <body name="limb/4" pos="-0.106066017178 -0.035355339059 -0.141421356237" quat="1.0 0.0 0.0 0.0">
          <joint name="limbx/4" type="hinge" axis="1.0 0.0 0.0" pos="0.0 0.035355339059 0.035355339059" damping="1.0" stiffness="1.0" armature="1.0" range="0.0 1.0471975511965976" />
          <geom name="limb/4" type="capsule" size="0.05 0.225" pos="0.0 -0.159099025767 -0.159099025767" quat="0.382683432365 0.923879532511 0.0 0.0" density="500.0" friction="0.7 0.1 0.1" />
        </body>
        <body name="limb/5" pos="-0.176776695296 0.0 -0.226776695296" quat="1.0 0.0 0.0 0.0">
          <joint name="limbx/5" type="hinge" axis="1.0 0.0 0.0" pos="0.0 0.0 0.05" damping="1.0" stiffness="1.0" armature="1.0" range="-0.5235987755982988 0.5235987755982988" />
          <joint name="limby/5" type="hinge" axis="0.0 1.0 0.0" pos="0.0 0.0 0.05" damping="1.0" stiffness="1.0" armature="1.0" range="-0.5235987755982988 0.0" />
          <geom name="limb/5" type="capsule" size="0.05 0.225" pos="0.0 0.0 -0.225" quat="0.0 1.0 0.0 0.0" density="500.0" friction="0.7 0.1 0.1" />
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="limbx/0" joint="limbx/0" gear="150.0" ctrlrange="-1.0 1.0" />
    <motor name="limby/0" joint="limby/0" gear="200.0" ctrlrange="-1.0 1.0" />
    <motor name="limbx/1" joint="limbx/1" gear="150.0" ctrlrange="-1.0 1.0" />
    <motor name="limby/1" joint="limby/1" gear="200.0" ctrlrange="-1.0 1.0" />
    <motor name="limby/2" joint="limby/2" gear="200.0" ctrlrange="-1.0 1.0" />
    <motor name="limbx/3" joint="limbx/3" gear="250.0" ctrlrange="-1.0 1.0" />
    <motor name="limbx/4" joint="limbx/4" gear="250.0" ctrlrange="-1.0 1.0" />
    <motor name="limbx/5" joint="limbx/5" gear="150.0" ctrlrange="-1.0 1.0" />
    <motor name="limby/5" joint="limby/5" gear="300.0" ctrlrange="-1.0 1.0" />
  </actuator>
  <contact>
    <exclude name="limb/3:limb/4" body1="limb/3" body2="limb/4" />
  </contact>
</mujoco>
