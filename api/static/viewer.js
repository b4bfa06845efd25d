// The plan viewer: the structure coloured by per-facet coverage, skeleton, viewpoints, the flown path.
// Colours and the initial view are the PNG preview's (api/render.py).
import * as THREE from '/static/vendor/three.bundle.min.js';
import { api, ApiError, downloadLink, duration, el, metres, pct } from '/static/common.js';

const COVERED = 0x2ea043, UNCOVERED = 0xd63031, UNKNOWN = 0x969696;
const SORTIE_COLOURS = [0x1f77b4, 0x9467bd, 0x17becf, 0xff7f0e, 0x8c564b, 0xe377c2];
const GAP_FILL = 0x4d5566, VIEWPOINT = 0xffc400, DETOUR = 0xff7f0e, SKELETON = 0x282828, TRANSIT = 0x9aa3b2;
const AZIMUTH_DEG = -60, ELEVATION_DEG = 25;     // render.py's fixed oblique view
const POLL_MS = 1000;

const planId = decodeURIComponent(location.pathname.split('/')[2]);
const $ = (id) => document.getElementById(id);

function setState(state, text) {
  document.body.dataset.state = state;
  if (text !== undefined) $('status').textContent = text;
}

async function main() {
  let plan;
  // while queued or running: progress, then the result without a reload
  for (;;) {
    plan = await api(`/plans/${encodeURIComponent(planId)}`);
    $('title').textContent = plan.mesh.filename;
    document.title = `${plan.mesh.filename} – plan viewer`;
    if (plan.status !== 'queued' && plan.status !== 'running') break;
    setState('progress', plan.status === 'queued' ? 'Queued' : 'Planning…');
    $('progress').hidden = false;
    $('progress-bar').style.width = `${plan.progress.percent}%`;
    $('progress-text').textContent = `${plan.progress.stage}: ${plan.progress.percent.toFixed(0)} %`;
    await new Promise((r) => setTimeout(r, POLL_MS));
  }
  $('progress').hidden = true;
  if (plan.status !== 'succeeded') {
    const why = plan.error ? `${plan.error.message} (${plan.error.code})` : 'The plan was canceled.';
    throw new ApiError(409, plan.error ? plan.error.code : 'plan_canceled', `Plan ${plan.status}: ${why}`);
  }
  setState('loading', 'Loading the plan…');
  const [doc, meshBuffer, coverage] = await Promise.all([
    api(plan.links.plan),
    api(plan.links.mesh, 'buffer'),
    // an older plan stored no coverage (no link): the mesh shows grey
    plan.links.coverage ? api(plan.links.coverage) : Promise.resolve(null),
  ]);
  showStats(plan, doc, coverage);
  showLinks(plan);
  const view = new View($('scene'));
  view.build(doc, meshBuffer, coverage);
  $('layers-section').hidden = false;
  view.render();
  setState('ready', `Succeeded ${plan.finished_at ? new Date(plan.finished_at).toLocaleString() : ''}`);
  window.viewer = view;     // for the console and the browser test
}

function statRow(table, key, label, value, text) {
  table.append(el('tr', { 'data-stat': key, 'data-value': value == null ? '' : String(value) },
    el('th', {}, label), el('td', { class: 'num' }, text)));
}

function showStats(plan, doc, coverage) {
  const s = doc.stats, t = $('stats');
  t.replaceChildren();
  statRow(t, 'coverage', 'Coverage (facets)', s.coverage,
    `${pct(s.coverage)} (${s.covered_facets ?? coverage?.covered_facets ?? '?'} / ${s.facets ?? doc.mesh.triangles})`);
  statRow(t, 'coverage_area', 'Coverage (area)', s.coverage_area, pct(s.coverage_area));
  statRow(t, 'coverage_inspectable', 'Coverage (inspectable)', s.coverage_inspectable, pct(s.coverage_inspectable));
  statRow(t, 'viewpoints', 'Viewpoints', s.viewpoints, String(s.viewpoints));
  statRow(t, 'path_length', 'Path length', s.path_length, metres(s.path_length));
  statRow(t, 'min_clearance', 'Min clearance', s.min_clearance, metres(s.min_clearance));
  if (s.sorties !== undefined) statRow(t, 'sorties', 'Sorties', s.sorties, String(s.sorties));
  statRow(t, 'flight_time_s', 'Flight time', s.flight_time_s, duration(s.flight_time_s));
  const planning = s.timings ? s.timings.total : undefined;
  statRow(t, 'planning_time_s', 'Planning time', planning, duration(planning));
  const w = $('warnings');
  w.replaceChildren(...(s.warnings.length ? s.warnings.map((m) => el('li', {}, m)) : [el('li', {}, 'none')]));
  w.dataset.count = String(s.warnings.length);
  $('stats-section').hidden = false;
}

function showLinks(plan) {
  const ul = $('links');
  ul.replaceChildren(
    el('li', {}, downloadLink(plan.links.plan, 'plan document (JSON)', `plan-${plan.id}.json`)),
    el('li', {}, downloadLink(plan.links.preview, 'preview (PNG)', `plan-${plan.id}.png`)),
    ...Object.entries(plan.links.exports).map(([fmt, href]) => el('li', {}, downloadLink(href, `export: ${fmt}`))));
  $('links-section').hidden = false;
}

class View {
  constructor(container) {
    this.container = container;
    this.renderer = new THREE.WebGLRenderer({ antialias: true });
    this.renderer.setPixelRatio(window.devicePixelRatio);
    this.renderer.setClearColor(0xf4f6f8);
    container.append(this.renderer.domElement);
    this.scene = new THREE.Scene();
    this.camera = new THREE.PerspectiveCamera(40, 1, 0.1, 1e6);
    this.camera.up.set(0, 0, 1);      // the plan is z up
    this.controls = new THREE.OrbitControls(this.camera, this.renderer.domElement);
    // drawn on demand: nothing moves unless the user does
    this.controls.addEventListener('change', () => this.render());
    new ResizeObserver(() => this.resize()).observe(container);
    this.layers = {};
    this.resize();
  }

  resize() {
    const w = this.container.clientWidth || 1, h = this.container.clientHeight || 1;
    this.renderer.setSize(w, h);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.render();
  }

  render() { this.renderer.render(this.scene, this.camera); }

  addLayer(name, label, object, legend) {
    this.scene.add(object);
    this.layers[name] = object;
    const box = el('input', { type: 'checkbox', checked: true });
    box.dataset.layer = name;
    box.addEventListener('change', () => { object.visible = box.checked; this.render(); });
    $('layers').append(el('label', {}, box, ' ' + label));
    for (const [colour, text] of legend) {
      const li = el('li', {}, text);
      li.style.setProperty('--swatch', '#' + colour.toString(16).padStart(6, '0'));
      $('legend').append(li);
    }
  }

  build(doc, meshBuffer, coverage) {
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x667788, 1.6));
    const sun = new THREE.DirectionalLight(0xffffff, 1.8);
    sun.position.set(-0.4, -0.8, 1.0);
    this.scene.add(sun);

    const mesh = structureMesh(meshBuffer, coverage);
    mesh.geometry.computeBoundingSphere();
    const size = Math.max(mesh.geometry.boundingSphere.radius, 1);
    this.addLayer('mesh', 'Structure', mesh, coverage
      ? [[COVERED, 'covered facet'], [UNCOVERED, 'uncovered facet']] : [[UNKNOWN, 'facet (no coverage stored)']]);
    this.addLayer('skeleton', 'Skeleton', skeletonLines(doc), [[SKELETON, 'skeleton curve']]);
    const vps = viewpointMarkers(doc, size);
    this.addLayer('viewpoints', 'Viewpoints', vps, [[VIEWPOINT, 'viewpoint, line = view direction']]);
    const { group, legend } = pathLines(doc);
    this.addLayer('path', 'Flight path', group, legend);

    // the preview's oblique view, far enough to see the structure and the whole flight
    const sphere = new THREE.Box3().setFromObject(this.scene).getBoundingSphere(new THREE.Sphere());
    const a = (AZIMUTH_DEG * Math.PI) / 180, e = (ELEVATION_DEG * Math.PI) / 180;
    const dist = (sphere.radius / Math.sin((this.camera.fov * Math.PI) / 360)) * 0.95;
    const eye = new THREE.Vector3(Math.cos(e) * Math.cos(a), Math.cos(e) * Math.sin(a), Math.sin(e));
    this.camera.position.copy(sphere.center).addScaledVector(eye, dist);
    this.camera.near = dist / 1000;
    this.camera.far = dist * 20;
    this.camera.updateProjectionMatrix();
    this.controls.target.copy(sphere.center);
    this.controls.update();
  }
}

function structureMesh(buffer, coverage) {
  const head = new DataView(buffer);
  const nv = head.getUint32(0, true), nf = head.getUint32(4, true);
  const verts = new Float32Array(buffer, 8, nv * 3);
  const faces = new Uint32Array(buffer, 8 + nv * 12, nf * 3);
  const bits = coverage ? Uint8Array.from(atob(coverage.bits), (c) => c.charCodeAt(0)) : null;
  // one vertex per corner: colours are per facet, and flat normals show the facets
  const pos = new Float32Array(nf * 9), col = new Float32Array(nf * 9);
  const cov = new THREE.Color(COVERED), unc = new THREE.Color(UNCOVERED), unk = new THREE.Color(UNKNOWN);
  for (let f = 0; f < nf; f++) {
    const c = bits ? ((bits[f >> 3] >> (f & 7)) & 1 ? cov : unc) : unk;
    for (let k = 0; k < 3; k++) {
      const v = faces[3 * f + k], o = 9 * f + 3 * k;
      pos[o] = verts[3 * v]; pos[o + 1] = verts[3 * v + 1]; pos[o + 2] = verts[3 * v + 2];
      col[o] = c.r; col[o + 1] = c.g; col[o + 2] = c.b;
    }
  }
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute('position', new THREE.BufferAttribute(pos, 3));
  geometry.setAttribute('color', new THREE.BufferAttribute(col, 3));
  geometry.computeVertexNormals();
  // polygon offset: lines and markers on the surface stay in front of it
  const material = new THREE.MeshLambertMaterial({ vertexColors: true, side: THREE.DoubleSide,
    polygonOffset: true, polygonOffsetFactor: 1, polygonOffsetUnits: 1 });
  return new THREE.Mesh(geometry, material);
}

function segments(points, colours) {
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute('position', new THREE.Float32BufferAttribute(points, 3));
  if (colours) geometry.setAttribute('color', new THREE.Float32BufferAttribute(colours, 3));
  return geometry;
}

function skeletonLines(doc) {
  const pts = [];
  for (const curve of doc.skeleton.curves) {
    for (let i = 0; i + 1 < curve.length; i++) pts.push(...curve[i], ...curve[i + 1]);
  }
  // seen through the structure, as the skeleton runs inside it
  const material = new THREE.LineBasicMaterial({ color: SKELETON, depthTest: false, transparent: true, opacity: 0.85 });
  const lines = new THREE.LineSegments(segments(pts), material);
  lines.renderOrder = 2;
  return lines;
}

function viewpointMarkers(doc, size) {
  const group = new THREE.Group();
  const n = doc.viewpoints.length;
  const radius = Math.max(size * 0.006, 0.05);
  const spheres = new THREE.InstancedMesh(new THREE.SphereGeometry(radius, 10, 6),
    new THREE.MeshLambertMaterial({ color: VIEWPOINT }), Math.max(n, 1));
  spheres.count = n;
  const m = new THREE.Matrix4(), dirs = [];
  const len = (doc.params.view_distance || size * 0.2) * 0.25;
  doc.viewpoints.forEach((vp, i) => {
    m.makeTranslation(vp.position[0], vp.position[1], vp.position[2]);
    spheres.setMatrixAt(i, m);
    dirs.push(...vp.position, ...vp.position.map((p, k) => p + vp.direction[k] * len));
  });
  group.add(spheres);
  group.add(new THREE.LineSegments(segments(dirs), new THREE.LineBasicMaterial({ color: 0xb38900 })));
  return group;
}

function pathLines(doc) {
  const group = new THREE.Group();
  const path = doc.path, pv = doc.path_viewpoints || [];
  const sorties = doc.sorties || [];
  const bySortie = sorties.length > 1;
  const colourOf = new Array(Math.max(path.length - 1, 0));
  const legend = [];
  if (bySortie) {
    for (const s of sorties) {
      const c = SORTIE_COLOURS[s.index % SORTIE_COLOURS.length];
      for (let j = s.path_range[0]; j < s.path_range[1] - 1; j++) colourOf[j] = c;
      legend.push([c, `sortie ${s.index + 1}`]);
    }
  } else {
    // one sortie: colour by the skeleton branch (curve) of the viewpoint flown last
    let curve = -1;
    const seen = new Set();
    for (let j = 0; j + 1 < path.length; j++) {
      if (pv[j] != null) curve = doc.viewpoints[pv[j]].curve;
      colourOf[j] = curve < 0 ? GAP_FILL : SORTIE_COLOURS[curve % SORTIE_COLOURS.length];
      seen.add(curve);
    }
    for (const c of [...seen].sort((x, y) => x - y)) {
      legend.push(c < 0 ? [GAP_FILL, 'path, gap fill'] : [SORTIE_COLOURS[c % SORTIE_COLOURS.length], `path, branch ${c}`]);
    }
  }
  const pts = [], cols = [], tmp = new THREE.Color();
  for (let j = 0; j + 1 < path.length; j++) {
    tmp.set(colourOf[j] ?? TRANSIT);
    pts.push(...path[j], ...path[j + 1]);
    cols.push(tmp.r, tmp.g, tmp.b, tmp.r, tmp.g, tmp.b);
  }
  group.add(new THREE.LineSegments(segments(pts, cols), new THREE.LineBasicMaterial({ vertexColors: true })));

  const transit = [];
  for (const s of sorties) {
    for (const way of [s.transit_in, s.transit_out]) {
      for (let i = 0; way && i + 1 < way.length; i++) transit.push(...way[i], ...way[i + 1]);
    }
  }
  if (transit.length) {
    group.add(new THREE.LineSegments(segments(transit), new THREE.LineBasicMaterial({ color: TRANSIT })));
    legend.push([TRANSIT, 'transit to and from take-off']);
  }
  // detour and connection points: path points that are not a viewpoint
  const detours = [];
  pv.forEach((v, j) => { if (v == null) detours.push(...path[j]); });
  if (detours.length) {
    group.add(new THREE.Points(segments(detours),
      new THREE.PointsMaterial({ color: DETOUR, size: 7, sizeAttenuation: false })));
    legend.push([DETOUR, 'detour / connection point']);
  }
  return { group, legend };
}

main().catch((e) => {
  console.warn('viewer:', e);     // a warning, not an error: a failed plan is an answer, not a page fault
  $('error').textContent = e instanceof ApiError ? `${e.message} (${e.code})` : `The viewer failed: ${e.message}`;
  $('error').hidden = false;
  setState('error', '');
});
