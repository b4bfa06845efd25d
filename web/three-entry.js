// The parts of three.js the plan viewer uses (api/static/viewer.js); `npm run build` bundles them,
// tree-shaken and minified, into api/static/vendor/three.bundle.min.js. Add a name here before using it.
export {
  AmbientLight, BufferAttribute, BufferGeometry, Color, DirectionalLight, DoubleSide, Float32BufferAttribute,
  Group, HemisphereLight, InstancedMesh, LineBasicMaterial, LineSegments, Line, Matrix4, Mesh,
  MeshBasicMaterial, MeshLambertMaterial, PerspectiveCamera, Points, PointsMaterial, Scene, SphereGeometry,
  Sphere, Box3, Vector3, WebGLRenderer, REVISION,
} from 'three';
export { OrbitControls } from 'three/examples/jsm/controls/OrbitControls.js';
